# One device call: bash benchmarks/gpu_job.sh JOB TIME_LIMIT_S  (run from the repo root on the GPU machine)
#   flat     reflexjax sweep experiments/sweep_flat.toml    (resumes if its checkpoints came along)
#   terrain  reflexjax sweep experiments/sweep_terrain.toml
#   both     flat and terrain at once (two processes, 40 % of GPU memory each); all = both, then bench
#   bench    benchmarks/bench_sweep.py (sweep vs one after another) + robustness tables of the shipped gaits
# Results are tarred into $OUT (the device returns files at most two folders deep).
source benchmarks/gpu_setup.sh || exit 1
# (not --xla_gpu_deterministic_ops: its cost on MJX scatters was not measured; GPU resume is then not bitwise)
job=$1; limit=${2:-450}
case $job in
  flat|terrain)
    res=experiments/results/sweep_$job
    resume=""; [ -d $res ] && resume="--resume"
    python -m reflexjax.cli sweep experiments/sweep_$job.toml --no-finish --time-limit $limit $resume \
      > $OUT/sweep_$job.json 2> $OUT/sweep_$job.err
    tail -3 $OUT/sweep_$job.err
    tar czf $OUT/sweep_$job.tgz $res ;;
  both|all)  # flat and terrain sweeps side by side on one GPU (each is latency-bound at a few hundred worlds)
    for j in flat terrain; do
      res=experiments/results/sweep_$j; resume=""; [ -d $res ] && resume="--resume"
      XLA_PYTHON_CLIENT_MEM_FRACTION=0.4 python -m reflexjax.cli sweep experiments/sweep_$j.toml --no-finish \
        --time-limit $limit $resume > $OUT/sweep_$j.json 2> $OUT/sweep_$j.err &
    done
    wait
    for j in flat terrain; do tail -3 $OUT/sweep_$j.err; tar czf $OUT/sweep_$j.tgz experiments/results/sweep_$j; done
    if [ $job = all ]; then  # then the sweep-vs-sequential timing, alone on the GPU
      python benchmarks/bench_sweep.py experiments/sweep_flat.toml --runs walk_0p8,walk_1p8,slope_up_8,slope_down_24 \
        --population 16 --duration 10 --generations 2 --out $OUT/sweep_bench.json 2> $OUT/bench.err | tail -5
    fi ;;
  bench)
    python benchmarks/bench_sweep.py experiments/sweep_flat.toml --runs walk_0p8,walk_1p8,slope_up_8,slope_down_24 \
      --population 16 --duration 10 --generations 2 --out $OUT/sweep_bench.json 2> $OUT/bench.err | tail -5 ;;
esac
nvidia-smi --query-gpu=name --format=csv,noheader
