# One device call: bash benchmarks/gpu_job.sh JOB [TIME_LIMIT_S]  (run from the repo root on the GPU machine)
#   flat | terrain | all   reflexjax sweep experiments/*/sweep_JOB.toml --time-limit (resumes if its checkpoints
#                          came along); all = every steady behaviour in one sweep (576 worlds per generation)
#   all+bench              all, then bench
#   (ONLY=run1,run2 restricts the sweep to those runs, e.g. while others advance on the CPU)
#   unroll                 profile_step.py on the paper ground at batch 16 (PROFILE_BATCHES; muscles, mjx.forward,
#                          ground, full step, at most PROFILE_LIMIT = 180 s each): the 25 muscle sub-steps rolled,
#                          unrolled, unrolled with [body] jacobian = "sparse"; with GEN_POPS=64 then a generation of
#                          shipped/walk_1p2_paper.toml (64 × 2 × 20 s) rolled and unrolled
#   gen                    final_cpu, then bench_throughput.py: one generation of shipped/walk_1p2_paper.toml (64 × 2 × 20 s, muscle
#                          loop unrolled) per [body] step_unroll in STEP_UNROLLS (default 1 2 4, at most GEN_LIMIT s
#                          each), then step_unroll 1 with XLA command buffers over loops (CB_FLAGS); final_cpu first
#   final_cpu              time_to_walk seed 3's stage-B final selection made again from its committed checkpoint
#                          ([optimizer] final_device = "cpu": the host's cores), its summary.json into $OUT
#   bench                  benchmarks/bench_sweep.py: 4 runs as one sweep vs one after another, same GPU
#   split                  issue 5's split study: stage A (sweep_split.toml, populations 16/64/256 from the
#                          starting vector, each stops at its first target generation), then stage B
#                          (sweep_split_b.toml) from the stage-A run that got there in the least wall time;
#                          resumes both from runs/ (carry runs/ or rerun on the warm machine); stage A gets
#                          A_LIMIT s (default 2/3 of the limit; A_LIMIT=1 once a run has reached its target)
#   split_b                stage B alone (sweep_split_b.toml, populations 16 and 64) from the committed stage-A
#                          winner, no final selection (it runs on the CPU: reflexjax sweep ... --resume), into
#                          $OUT/split_b.tgz (extract at the repo root)
#   det                    the shipped gait's stim and robustness terrain with XLA_FLAGS=--xla_gpu_deterministic_ops
#                          (are identical worlds of one batch identical on the GPU?), into $OUT/det.tgz
#   ramp                   the rough-terrain gait on the graded track (sweep_ramp.toml: ±0.5 → ±10 cm over 20 m,
#                          population 96 × 4 terrain seeds), resumes from runs/sweep_ramp or the committed
#                          experiments/results/sweep_ramp; extract with tar xzf sweep_ramp.tgz -C experiments/results
#   m6                     stage 2 of the rough-terrain gait (sweep_m6.toml: graded track to ±6 cm, population
#                          128 × 8 terrain seeds, mean cost), resumes like ramp; tar xzf sweep_m6.tgz -C experiments/results
#   rough                  the rough-terrain curriculum (sweep_rough.toml: ±1/2/4 cm side by side, point contact),
#                          resumes from runs/sweep_rough, else from the committed experiments/results/sweep_rough
#   robust                 issue 7's four commands (robustness terrain, push, analyse modules, stim) for each
#                          PARAMS:NAME in $ROBUST (default the shipped gait), into $OUT/robust.tgz (NAME/...)
#   robust_par             the same with the four commands of each gait side by side (shorter device time)
#   paper                  benchmarks/bench_contact.py (paper ground vs MuJoCo contact at batches 16, 256, 4096; at most
#                          BENCH_LIMIT s), benchmarks/profile_step.py (PROFILE_BATCHES, at most PROFILE_LIMIT s, with a
#                          jax.profiler trace summarised into trace_summary.json), with GEN_POPS=64 one generation of
#                          shipped/walk_1p2_paper.toml per population (bench_throughput.py --gen-config, at most
#                          GEN_LIMIT s), then (unless NO_ROUGH is set) the paper-ground rough-terrain gait (optimize
#                          experiments/rough_ramp_paper.toml from the steady paper-ground gait, resumes from
#                          runs/rough_ramp_paper) until the limit; tar xzf rough_ramp_paper.tgz at the repo root
#   repertoire             the repertoire campaign (experiments/repertoire/repertoire.toml: every steady behaviour on
#                          the paper ground, one sweep), until the limit, resuming from runs/repertoire or the committed
#                          experiments/results/repertoire; tar xzf repertoire.tgz -C experiments/results
#   paper+repertoire       paper without the rough stage, then repertoire
#   grades                 the grade curriculum's first stage (experiments/repertoire/grades.toml: slopes 4 % up and
#                          12 % down, 5 cm stairs, from the campaign's 1.2 m/s gait), like repertoire;
#                          tar xzf grades.tgz -C experiments/results
#   ladder                 experiments/repertoire/ladder.toml like grades (ONLY=run1,run2; from the git-ignored snapshot
#                          _ladder/ of experiments/results/ladder when carried; [body] mass_factor "mjx" on the GPU,
#                          which a resume may change); tar xzf ladder.tgz -C experiments/results
#   ttw                    benchmarks/time_to_walk.py: 4 seeds of experiments/studies/time_to_walk_a.toml (paper ground,
#                          public vector, population 64) then time_to_walk_b.toml, SIGTERM at the limit (resumes from
#                          runs/time_to_walk on a warm machine, else from the committed experiments/results/time_to_walk);
#                          tar xzf time_to_walk.tgz -C experiments/results
#   levers                 one generation of shipped/walk_1p2_paper.toml (64 × 2 × 20 s, at most GEN_LIMIT = 150 s
#                          each) per setting in LEVERS (default "mjx jax sparse": [body] mass_factor, or jacobian =
#                          "sparse"; tree:DIR: the same generation in the git-ignored tree DIR, carried, e.g. this
#                          commit with one change); then (TRACE set) a trace of 20 full steps at batch 16 with mass_factor
#                          TRACE_FACTOR (default jax) and the census of its optimised HLO (benchmarks/hlo_census.py)
#   table21                issue 21's table: bench_throughput.py's full step at BATCHES (default 16,64,256,4096; 25
#                          muscle sub-steps, the public vector) and one generation of 64 × 2 × 20 s, before (the tree
#                          in _before/: main at the filing, MuJoCo contact, its experiments/walk_1p2.toml) and
#                          after (this tree's defaults, shipped/walk_1p2_paper.toml)
#                          (make _before/ first: mkdir _before && git archive 00b016f reflexjax mjcf
#                          experiments/walk_1p2.toml experiments/results/split_gpu/sweep_split/split_a_p64/best_params.json
#                          | tar x -C _before; echo /_before/ >> .git/info/exclude; carry it with .whl)
# Results are tarred into $OUT (the device returns files at most two folders deep).
source benchmarks/gpu_setup.sh || exit 1
# (not --xla_gpu_deterministic_ops: its cost on MJX scatters was not measured; GPU resume is then not bitwise)
job=$1; limit=${2:-450}
sweep() {  # works in runs/ (git-ignored, so it survives between calls while the machine stays warm)
  res=runs/sweep_$1; resume=""
  [ ! -d $res ] && [ -d experiments/results/sweep_$1 ] && mkdir -p runs && cp -r experiments/results/sweep_$1 $res
  [ -d $res ] && resume="--resume"
  python -m reflexjax.cli sweep experiments/*/sweep_$1.toml --out $res --no-finish --time-limit $limit $resume ${ONLY:+--only $ONLY} \
    > $OUT/sweep_$1.json 2> $OUT/sweep_$1.err
  tail -3 $OUT/sweep_$1.err
  tar czf $OUT/sweep_$1.tgz -C runs sweep_$1  # extract with: tar xzf sweep_X.tgz -C experiments/results
}
bench() {
  python benchmarks/bench_sweep.py experiments/behaviours/sweep_flat.toml --runs walk_0p8,walk_1p8,slope_up_8,slope_down_24 \
    --population 16 --duration 10 --generations 3 --out $OUT/sweep_bench.json 2> $OUT/bench.err | tail -5
}
unroll() {  # the paper ground's step by phase at batch 16: muscle loop rolled / unrolled, MJX's sparse mass matrix
  for v in "1 dense" "25 dense" "25 sparse"; do set -- $v
    timeout ${PROFILE_LIMIT:-180} python benchmarks/profile_step.py --batches ${PROFILE_BATCHES:-16} \
      --only "muscles,mjx.forward,paper,full" --unroll $1 --jacobian $2 --out $OUT/profile_u$1_$2.json \
      2>&1 > $OUT/profile_u$1_$2.md | grep '^#'
  done
  [ -n "$GEN_POPS" ] && timeout ${GEN_LIMIT:-240} python benchmarks/bench_throughput.py --no-steps --no-c \
    --pops $GEN_POPS --gen-unroll 1,25 --gen-config experiments/shipped/walk_1p2_paper.toml --repeats 2 \
    --out $OUT/generation.json 2>> $OUT/unroll.err | grep '^{'
}
split() {  # stage A gets A_LIMIT s (default 2/3 of the limit); 60 s stay for stage B's final selection
  t0=$SECONDS
  python -m reflexjax.cli sweep experiments/studies/sweep_split.toml --resume --time-limit ${A_LIMIT:-$((limit * 2 / 3))} \
    > $OUT/split_a.json 2> $OUT/split_a.err
  grep -v warp $OUT/split_a.err | tail -3
  tar czf $OUT/split.tgz runs/sweep_split 2>/dev/null  # extract at the repo root: tar xzf split.tgz
  python benchmarks/split_pick.py runs/sweep_split runs/split_a > $OUT/split_pick.txt; cat $OUT/split_pick.txt
  if [ -f runs/split_a/best_params.json ] && [ $((limit - SECONDS + t0 - 60)) -gt 30 ]; then
    python -m reflexjax.cli sweep experiments/studies/sweep_split_b.toml --resume --time-limit $((limit - SECONDS + t0 - 60)) \
      > $OUT/split_b.json 2> $OUT/split_b.err
    grep -v warp $OUT/split_b.err | tail -3
  fi
  tar czf $OUT/split.tgz runs/sweep_split runs/split_a runs/sweep_split_b 2>/dev/null
}
split_b() {
  mkdir -p runs/split_a && cp experiments/results/split_gpu/sweep_split/split_a_p64/best_params.json runs/split_a/
  python -m reflexjax.cli sweep experiments/studies/sweep_split_b.toml --no-finish --resume --time-limit $limit \
    > $OUT/split_b.json 2> $OUT/split_b.err
  grep -v warp $OUT/split_b.err | tail -4
  tar czf $OUT/split_b.tgz runs/sweep_split_b
}
det() {
  d=$OUT/det; mkdir -p $d; p=experiments/results/walk_1p2/best_params.json
  for c in "stim:stim" "robustness terrain:terrain"; do
    t=$SECONDS; XLA_FLAGS=--xla_gpu_deterministic_ops=true python -m reflexjax.cli ${c%%:*} $p --out $d/${c##*:} \
      > $d/${c##*:}.log 2>&1
    echo "XLA_FLAGS=--xla_gpu_deterministic_ops=true reflexjax ${c%%:*} $p: rc=$? wall $((SECONDS - t)) s" | tee -a $d/times.txt
  done
  tar czf $OUT/det.tgz -C $OUT det
}
rough() {  # resumes from the committed experiments/results/sweep_rough unless runs/sweep_rough came along
  [ ! -d runs/sweep_rough ] && [ -d experiments/results/sweep_rough ] && mkdir -p runs && cp -r experiments/results/sweep_rough runs/
  python -m reflexjax.cli sweep experiments/studies/sweep_rough.toml --no-finish --time-limit $limit --resume \
    > $OUT/sweep_rough.json 2> $OUT/sweep_rough.err
  grep -v warp $OUT/sweep_rough.err | tail -4
  tar czf $OUT/sweep_rough.tgz runs/sweep_rough  # extract at the repo root
}
robust() {  # each command's wall time (compile included) goes to $OUT/robust/NAME/times.txt
  for pair in ${ROBUST:-experiments/results/walk_1p2/best_params.json:walk_1p2}; do
    p=${pair%%:*}; d=$OUT/robust/${pair##*:}; mkdir -p $d
    for c in "robustness terrain:robustness_terrain" "robustness push:robustness_push" "analyse modules:modules" "stim:stim"; do
      t=$SECONDS; python -m reflexjax.cli ${c%%:*} $p --out $d/${c##*:} > $d/${c##*:}.log 2>&1
      echo "reflexjax ${c%%:*} $p --out ${c##*:}: rc=$? wall $((SECONDS - t)) s" | tee -a $d/times.txt
      tar czf $OUT/robust.tgz -C $OUT robust  # after each command: a call cut at its limit keeps the finished ones
    done
  done
}
robust_par() {  # robust with each gait's four commands side by side: their compiles overlap on the host's cores
  # and each process gets a fifth of the GPU memory; times.txt says that the wall times are of shared runs
  for pair in ${ROBUST:-experiments/results/walk_1p2/best_params.json:walk_1p2}; do
    p=${pair%%:*}; n=${pair##*:}; d=$OUT/robust/$n; mkdir -p $d; t0=$SECONDS
    for c in "robustness terrain:robustness_terrain" "robustness push:robustness_push" "analyse modules:modules" "stim:stim"; do
      ( t=$SECONDS; XLA_PYTHON_CLIENT_MEM_FRACTION=0.2 python -m reflexjax.cli ${c%%:*} $p --out $d/${c##*:} \
          > $d/${c##*:}.log 2>&1
        echo "reflexjax ${c%%:*} $p --out ${c##*:}: rc=$? wall $((SECONDS - t)) s (four commands side by side on one GPU)" \
          | tee -a $d/times.txt
        tar czf $OUT/robust_${n}_${c##*:}.tgz -C $OUT robust/$n/${c##*:} robust/$n/${c##*:}.log ) &
    done
    wait
    echo "the four side by side: wall $((SECONDS - t0)) s" | tee -a $d/times.txt
  done
  tar czf $OUT/robust.tgz -C $OUT robust && rm -f $OUT/robust_*.tgz
}
paper() {  # at most 8 files come back: the stderr of every step goes to paper.err
  timeout ${BENCH_LIMIT:-240} python benchmarks/bench_contact.py --batches ${BATCHES:-16,256,4096} --steps 400 --repeats 3 \
    --out $OUT/contact_bench.json > $OUT/contact_bench.md 2>> $OUT/paper.err
  cat $OUT/contact_bench.md
  timeout ${PROFILE_LIMIT:-200} python benchmarks/profile_step.py --batches ${PROFILE_BATCHES:-16,4096} --out $OUT/profile.json \
    --trace /tmp/trace > $OUT/profile.md 2>> $OUT/paper.err
  cat $OUT/profile.md; cp /tmp/trace/summary.json $OUT/trace_summary.json 2>/dev/null
  [ -n "$GEN_POPS" ] && timeout ${GEN_LIMIT:-200} python benchmarks/bench_throughput.py --no-steps --no-c --pops $GEN_POPS \
    --gen-config experiments/shipped/walk_1p2_paper.toml --repeats 2 --out $OUT/generation.json 2>> $OUT/paper.err | grep '^{'
  [ -n "$NO_ROUGH" ] && return
  q=runs/rough_ramp_paper; resume=""; [ -d $q/checkpoints ] && resume="--resume"
  timeout -s TERM -k 40 $((limit - SECONDS)) python -m reflexjax.cli optimize experiments/rough_ramp_paper.toml --out $q \
    $resume > $OUT/rough_opt.json 2>> $OUT/paper.err
  echo "rough optimize rc=$?"; grep -v warp $OUT/paper.err | tail -3
  tar czf $OUT/rough_ramp_paper.tgz runs/rough_ramp_paper
}
campaign() {  # campaign NAME: experiments/repertoire/NAME.toml, resuming from runs/NAME, else the committed
  # experiments/results/NAME; tar xzf NAME.tgz -C experiments/results
  n=$1
  [ ! -d runs/$n ] && [ -d experiments/results/$n ] && mkdir -p runs && cp -r experiments/results/$n runs/
  resume=""; [ -d runs/$n ] && resume="--resume"
  timeout -s TERM -k 40 $((limit - SECONDS)) python -m reflexjax.cli sweep experiments/repertoire/$n.toml \
    --out runs/$n --no-finish --time-limit $((limit - SECONDS - 60)) $resume ${ONLY:+--only $ONLY} > $OUT/$n.json 2> $OUT/$n.err
  echo "$n sweep rc=$?"; grep -v warp $OUT/$n.err | tail -3
  tar czf $OUT/$n.tgz -C runs $n
}
repertoire() { campaign repertoire; }
ladder() {  # the ladder (ONLY=...), from the carried snapshot _ladder/ of experiments/results/ladder if there
  [ -d _ladder ] && [ ! -d runs/ladder ] && mkdir -p runs && cp -r _ladder runs/ladder
  # "jax" is the CPU's choice; on a GPU its first generation had not ended in 90 s where "mjx" took 49 s (JOURNAL)
  sed -i 's/^mass_factor = "jax".*/mass_factor = "mjx"/' experiments/repertoire/*.toml
  campaign ladder
}
ttw() {  # a final selection past the limit is stopped by SIGTERM (checkpointed) and made by the next call
  [ ! -d runs/time_to_walk ] && [ -d experiments/results/time_to_walk ] && mkdir -p runs && cp -r experiments/results/time_to_walk runs/
  timeout -s TERM -k 60 $limit python benchmarks/time_to_walk.py experiments/studies/time_to_walk_a.toml \
    --stage-b experiments/studies/time_to_walk_b.toml --out runs/time_to_walk --population 64 --time-limit $((limit - 60)) \
    > $OUT/ttw.md 2> $OUT/ttw.err
  cat $OUT/ttw.md; grep -v warp $OUT/ttw.err | tail -3
  tar czf $OUT/time_to_walk.tgz -C runs time_to_walk
}
gen() {  # final_cpu, then one generation of shipped/walk_1p2_paper.toml (64 × 2 × 20 s, muscle loop unrolled) per
  # time-loop unroll (STEP_UNROLLS), then with XLA command buffers over loops (CB_FLAGS)
  final_cpu
  g="--no-steps --no-c --pops 64 --gen-unroll 25 --gen-config experiments/shipped/walk_1p2_paper.toml --repeats 2"
  for su in ${STEP_UNROLLS:-1 2 4}; do
    timeout ${GEN_LIMIT:-200} python benchmarks/bench_throughput.py $g --gen-step-unroll $su --out $OUT/generation_su$su.json \
      2>> $OUT/gen.err | grep '^{'
  done
  XLA_FLAGS="${CB_FLAGS:---xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1}" \
    timeout $((limit - SECONDS)) python benchmarks/bench_throughput.py $g --out $OUT/generation_cb.json 2>> $OUT/gen.err | grep '^{'
}
final_cpu() {  # time_to_walk seed 3's stage-B final selection made again ([optimizer] final_device = "cpu")
  d=runs/ttw_sel; rm -rf $d; mkdir -p runs; cp -r experiments/results/time_to_walk $d; rm -f $d/b/seed3/best_params.json $d/b/seed3/summary.json
  sed -i "s#/work/main/runs/time_to_walk#$PWD/$d#g; s#/work/main/#$PWD/#g" $d/b/sweep.toml $d/seed*_b.toml
  timeout -s TERM -k 30 ${FINAL_LIMIT:-200} python -m reflexjax.cli sweep $d/b/sweep.toml --out $d/b --resume --only seed3 \
    > $OUT/final_cpu.json 2> $OUT/final_cpu.err
  echo "final selection rc=$?"; grep -v warp $OUT/final_cpu.err | tail -3; cp $d/b/seed3/summary.json $OUT/final_cpu_summary.json
}
levers() {  # one generation of the shipped config per setting in LEVERS, then (TRACE set) a trace and HLO census
  mkdir -p /tmp/ba
  g="--no-steps --no-c --pops 64 --repeats 2 --gen-config experiments/shipped/walk_1p2_paper.toml"
  for v in ${LEVERS:-mjx jax sparse}; do
    d=.; case $v in sparse) o="--jacobian sparse" ;; tree:*) d=${v#tree:}; o="--mass-factor mjx" ;; *) o="--mass-factor $v" ;; esac
    (cd $d && PYTHONPATH=/tmp/site:$PWD timeout ${GEN_LIMIT:-150} python benchmarks/bench_throughput.py $g $o \
      --out /tmp/ba/gen_${v#tree:}.json >> $OUT/levers.jsonl 2>> $OUT/levers.err)
  done
  grep '^{' $OUT/levers.jsonl | cut -c1-400; tar czf $OUT/levers_json.tgz -C /tmp ba
  [ -z "$TRACE" ] || [ $((limit - SECONDS)) -lt 60 ] && return
  XLA_FLAGS="--xla_dump_to=/tmp/dump --xla_dump_hlo_as_text" timeout $((limit - SECONDS - 15)) python benchmarks/profile_step.py \
    --batches 16 --only "full" --unroll 25 --mass-factor ${TRACE_FACTOR:-jax} --steps 50 --trace /tmp/trace \
    > $OUT/trace_full.md 2>> $OUT/levers.err
  cp /tmp/trace/summary.json $OUT/trace_summary.json 2>/dev/null
  python benchmarks/hlo_census.py /tmp/dump > $OUT/hlo_census.txt 2>> $OUT/levers.err; head -30 $OUT/hlo_census.txt
}
table21() {  # issue 21's table alone: before and after (the default "mjx"), steps then one generation each
  cp benchmarks/bench_throughput.py _before/benchmarks/; mkdir -p /tmp/ba
  st="--substeps 25 --batches ${BATCHES:-16,64,256,4096} --steps 200 --repeats 3 --no-c --no-bare"
  (cd _before && PYTHONPATH=/tmp/site timeout 150 python benchmarks/bench_throughput.py $st \
    --out /tmp/ba/before_steps.json >> $OUT/t21_rows.jsonl 2>> $OUT/t21.err)
  timeout 130 python benchmarks/bench_throughput.py $st --out /tmp/ba/after_steps_mjx.json >> $OUT/t21_rows.jsonl 2>> $OUT/t21.err
  timeout 100 python benchmarks/bench_throughput.py --no-steps --no-c --pops 64 --repeats 2 \
    --gen-config experiments/shipped/walk_1p2_paper.toml --out /tmp/ba/after_gen_mjx.json >> $OUT/t21_rows.jsonl 2>> $OUT/t21.err
  (cd _before && PYTHONPATH=/tmp/site timeout $((limit - SECONDS - 10)) python benchmarks/bench_throughput.py \
    --no-steps --no-c --pops 64 --repeats 2 --gen-config experiments/walk_1p2.toml --out /tmp/ba/before_gen.json \
    >> $OUT/t21_rows.jsonl 2>> $OUT/t21.err)
  grep '^{' $OUT/t21_rows.jsonl | cut -c1-300; tar czf $OUT/t21_json.tgz -C /tmp ba
}
case $job in
  flat|terrain|all|ramp|m6) sweep $job ;;
  all+bench) sweep all; bench ;;
  bench) bench ;;
  unroll) unroll ;;
  split) split ;;
  split_b) split_b ;;
  det) det ;;
  rough) rough ;;
  robust) robust ;;
  robust_par) robust_par ;;
  paper) paper ;;
  paper+repertoire) NO_ROUGH=1 paper; repertoire ;;
  repertoire) repertoire ;;
  grades) campaign grades ;;
  ladder) ladder ;;
  ttw) ttw ;;
  levers) levers ;;
  table21) table21 ;;
  gen) gen ;;
  final_cpu) final_cpu ;;
  ttw+final_cpu) ttw; final_cpu ;;
  split+rough) split; limit=$((limit - SECONDS)); rough ;;
esac
nvidia-smi --query-gpu=name --format=csv,noheader
