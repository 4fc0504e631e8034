"""The wheel holds every subpackage and the data `reflexjax demo` needs (shipped gait, MJCF)."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_pyproject_lists_every_subpackage_and_the_mjcf() -> None:
    st = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for p in (ROOT / "reflexjax").rglob("__init__.py")
        if "data" not in p.parts
    }
    assert found <= set(st["packages"]), f"add {sorted(found - set(st['packages']))} to [tool.setuptools] packages"
    assert st["package-dir"]["reflexjax.mjcf"] == "mjcf" and "*.xml" in st["package-data"]["reflexjax.mjcf"]
    assert {"human3d.xml", "human2d.xml"} <= {p.name for p in (ROOT / "mjcf").glob("*.xml")}
    assert (
        "data/*.json" in st["package-data"]["reflexjax"] and (ROOT / "reflexjax" / "data" / "walk_1p2.json").is_file()
    )
