#!/usr/bin/env bash
# One device call running the phases named in $PHASES (default "env tt"), in the order below, each
# under its own time limit so that a cut loses the least. Rows land in $OUT/*.jsonl.
#   env:   env throughput at 8192 envs, ours then Playground Go1 rough (PEER= skips it), then the
#          profile variants ($VARIANTS). ENV_TRACE=1 first traces the default env's rollout
#          (10 steps, twice) and summarises it by source line into env_trace.jsonl (trace and
#          HLO beside). ENV_AB="DIR ..." then runs the default env again in a copy of the tree
#          whose envs/ is DIR/envs, labelled with DIR/COMMIT, into env_throughput_ab.jsonl.
#   tt:    end-to-end train throughput ($TT_CONFIGS: MLP, dense MoE) at 8192 and 2048 envs,
#          the raw env at the same sizes (RAW= skips it), and Brax PPO on Go1 rough (BRAX=
#          skips it; TT_CONFIGS= RAW= runs it alone; SPLIT=1 adds rollout and update timed
#          apart); the raw env and Brax come first (a process of their own), then the configs
#          in the order given.
#          On an H100, 300 s covered the 8192-env rows only: give it TT_S=540, alone.
#          TT_XLA="F1;F2" runs the raw env (RAW= skips it) and the configs ($TT_XLA_CONFIGS,
#          default $TT_CONFIGS) again, with no Brax, under each XLA_FLAGS value F, TT_XLA_S each
#          (e.g. --xla_gpu_triton_gemm_any=true, which Playground's training scripts set).
#   prof:  the PPO update alone on a synthetic batch (update_profile.py: precisions; parts
#          unless PARTS= ) and a Perfetto trace with the optimized HLO unless TRACE=
#          ($OUT/perfetto_trace.json.gz, update_hlo.txt). PROF_AB="DIR ..." then runs the rows
#          ($PROF_AB_CONFIGS, default $PROF_CONFIGS) again in a copy of the tree whose agents/ is
#          DIR/agents, labelled with DIR/COMMIT, into update_profile_ab.jsonl: an A/B of other
#          agents/ (here: git archive C agents | tar x -C DIR; echo C > DIR/COMMIT; carry DIR).
#          XLA_AB="F1;F2" runs the rows again under each XLA_FLAGS value F, into
#          update_profile_xla.jsonl. The A/B rows skip the FLOP count (--no-flops).
#   learn: the runs of $LEARN_RUNS (default baseline_modified, moe_dense and the MLP on the
#          feet-and-trunk robot, "baseline_modified:feet_trunk"; CONFIG:bf16 computes its
#          networks in bfloat16, network.activation_dtype) side by side for TRAIN_S seconds
#          (stopped by SIGINT, checkpoint every 20 iterations; TRAIN_ARGS adds overrides to all,
#          e.g. TRAIN_ARGS=network.activation_dtype=bfloat16). A run whose /tmp/runs/<name> exists
#          (an earlier call on this warm machine) resumes instead. Then contact_profile.py under
#          each trained policy (PROFILE_S each; PROFILE_S=0 skips it: every run's metrics hold
#          the body-group contact fractions anyway). TAR=1 brings each run's latest params and
#          config back: cat agents.tgz.part-* | tar xz; kept here in .teachers/ (mv the parts
#          there) and carried, they are the distill phase's teachers on any later machine.
#          STATE=1 brings back each run's portable training state instead of its metrics file
#          (mjx_parkour.export training=true: agent, PRNG key, iteration, each env's level and
#          column, and metrics.jsonl; no env physics) as one tar in 15 MiB parts, state.tgz.part-*.
#          A later call on a fresh machine that carries them (in .state/) continues each run from
#          its state (continue_from=, a new run at the saved iteration; not bitwise), so that a
#          training of thousands of iterations goes on over calls. Every call that carries parts
#          keeps them in /tmp/state_parts (PHASES=none carries a part and runs nothing: the parts
#          of a state larger than one call carries go in over calls on a warm machine); the learn
#          phase starts once they make a whole tar, and not at all while they do not, rather than
#          start those runs afresh. A run of /tmp/runs (this warm machine's) resumes before a state.
#   eval:  for each run in /tmp/runs ($STAT_CONFIGS): the rocky field (statistical: 1024 robots
#          x 75 s, timed, one at a time, EVAL_S each) and the training terrains, then the report
#          protocol of $REPORT_CONFIGS side by side (REPORT_S; REPORT_CONFIGS= skips it).
#   distill: depth frames/s at $DEPTH_ENVS (default 1024 8192) for each march unroll in
#          $DEPTH_UNROLL (default 1 4), then one distillation iteration's env steps/s beside phase
#          1's training chunk at $DISTILL_TT_ENVS (default 1024) for $DISTILL_TT_CONFIGS (default
#          both; fresh teachers), all in depth_throughput.jsonl (DEPTH_S). Then, where a learn
#          phase (this call's or an earlier one on this machine) left /tmp/runs/<config>, or a
#          carried .teachers/ (an earlier learn phase's TAR=1 parts) holds <config>, the depth
#          student of each for DISTILL_S seconds side by side (mjx_parkour.distill
#          config=distill_depth, checkpoint every 10 iterations, DISTILL_ARGS adds overrides; a
#          student that an earlier call left in /tmp/distill/<config> resumes instead),
#          metrics in distill_<config>_metrics.jsonl, then the students side by side on the rocky
#          field (statistical protocol, with_teacher=true: the teacher's row beside, STUDENT_EVAL_S
#          in all; STUDENT_EVAL_ARGS adds overrides, e.g. num_robots=256) into
#          rocky_student_<config>.jsonl (rows of rocky_field.jsonl). DEPTH= skips the frames/s
#          rows, STUDENTS= the students (STUDENTS=moe_dense trains that one alone).
#          A call runs 10 minutes at most: PHASES=learn TAR=1 first, then PHASES=distill on the
#          same warm machine (its /tmp/runs stays) or with .teachers/ on another; in one call
#          (TRAIN_S=210, DISTILL_S=170, STUDENT_EVAL_S=75) the evaluations did not finish.
#   resume: resume_check.py (a run of RESUME_N + 1 iterations; its last one again, resumed from
#          the checkpoint at RESUME_N in a new process; $RESUME_CONFIG, default smoke) without
#          XLA flags, then with --xla_gpu_deterministic_ops=true, RESUME_S each, into
#          resume_check.jsonl (its rows: benchmarks/results/resume_check.jsonl). Alone: PHASES=resume.
#   seeds: num_seeds=N throughput (seeds_throughput.py): env steps/s over all seeds of each layout
#          SEEDSxENVS of $SEEDS_LAYOUTS (default "1x8192 4x2048 16x2048") for $SEEDS_CONFIGS
#          (default baseline_modified moe_dense), layout by layout, each in a process of its own
#          with its peak and compiled memory (the README's seeds x envs on one card; a layout that
#          does not fit is a row with oom), 4x2048's ratio to 1x8192 in its row; into
#          seeds_throughput.jsonl. SEEDS_S (default 560) in all, SEEDS_LAYOUT_S (240) a layout;
#          SEEDS_MEM (default 0.95) is its XLA_PYTHON_CLIENT_MEM_FRACTION. Alone: PHASES=seeds.
#   seeds_learn: the learning check of num_seeds=$SEEDS_N (default 4) x 2048 envs of
#          $SEEDS_RUNS (default baseline_modified moe_dense) side by side for SEEDS_TRAIN_S
#          seconds (default 480; SIGINT, checkpoint every 20 iterations; a run whose
#          /tmp/seed_runs/<config> exists resumes instead), then learning_summary.py (each seed,
#          the mean and band, terrain level's spread across seeds at matched iterations) into
#          seeds_learning.jsonl, the metrics as seeds_<config>_metrics.jsonl and the curves with
#          their bands (mjx_parkour.plot) as seeds_learning.png. Alone: PHASES=seeds_learn.
#   warp:  Playground's Go1 rough under impl=warp (MuJoCo Warp, Playground 0.2.0's default), the
#          same with Warp's overflow warnings off (warp-quiet: at Go1's 1 solver iteration each
#          world prints one from the GPU most steps) and impl=jax ($WARP_IMPLS) beside our default
#          robot at $WARP_ENVS (default 8192): env steps/s and compile; then our default model's
#          physics (PD and substeps alone) under MuJoCo Warp's own colliders (its warnings off)
#          and under ours (variants physics_warp and physics), into warp_peer.jsonl; warp_check.py
#          on the GPU; and last Brax PPO's wall-clock rate on each engine, whose length under Warp
#          is the least known (WARP_S in all).
#          warp-lang is larger than a call carries: benchmarks/warp_wheel.sh splits it into
#          .warp/part-*; every call that carries .warp/MANIFEST and a part keeps it in
#          /tmp/warp_parts (PHASES=none carries a part and runs nothing), and the phase runs once
#          all parts are there and their sum matches. Three calls back to back on one warm
#          machine: [.whl, .peers, .warp/MANIFEST, .warp/part-ac] with the first phases (or
#          [.peers, .warp/MANIFEST, .warp/part-ac] after a call that carried .whl), then part-aa
#          (PHASES=none), then part-ab with PHASES=warp.
# Before the call, here: git rev-parse --short HEAD > .device_commit, and carry [".whl",
# ".peers", ".device_commit"] (the copy there has no .git; see benchmarks/common.py commit()).
# .whl holds ../shared/tools/device-wheels.sh's wheels plus decorator (tfp-nightly imports it and
# the device image lacks it): python3 -m pip download --no-deps --only-binary=:all: \
#   --python-version 3.12 --implementation cp --platform manylinux_2_28_x86_64 -d .whl decorator==5.2.1
# .peers holds what --peers adds (brax, playground, jaxopt: about 8 MB), which only the phases
# with a peer need (env's Go1, tt's Brax, warp); a call that carries no peers leaves room for a
# teacher or a state. Both install into /tmp/site, which later calls on the warm machine keep.
set -u
if [ -f .warp/MANIFEST ]; then  # parts of warp-lang, kept on the warm machine across calls
  mkdir -p /tmp/warp_parts && cp .warp/MANIFEST .warp/part-* /tmp/warp_parts/ 2>/dev/null
  echo "warp parts here: $(ls /tmp/warp_parts | tr '\n' ' ')"
fi
if ls .state/state.tgz.part-* > /dev/null 2>&1; then  # portable states, kept across calls
  mkdir -p /tmp/state_parts && cp .state/state.tgz.part-* /tmp/state_parts/
  echo "state parts here: $(ls /tmp/state_parts | tr '\n' ' ')"
fi
if ls .teachers/agents.tgz.part-* > /dev/null 2>&1; then  # an earlier call's TAR=1 exports
  rm -rf /tmp/teachers && mkdir -p /tmp/teachers
  cat .teachers/agents.tgz.part-* | tar xz -C /tmp/teachers && echo "teachers here: $(ls /tmp/teachers | tr '\n' ' ')"
fi
wheels=$(ls .whl/*.whl .peers/*.whl 2>/dev/null)  # a later call on the warm machine may carry none
if [ -n "$wheels" ]; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site $wheels || exit 1
fi
[ -d /tmp/site ] || { echo "no wheels: carry .whl (benchmarks/gpu_call.sh's header)"; exit 1; }
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
export MJX_PARKOUR_COMMIT=$(cat .device_commit 2>/dev/null)
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee $OUT/gpu.txt
# Warp's per-call notes (its kernels' loads, MJX's one solver iteration) drown the logs.
quiet() { grep -v -i "import warp\|mujoco_warp\|iterations limit reached\|to disable the print warning\|^module .* load"; }
# The runs (training, distillation, evaluation), not the timings, share XLA's persistent
# compilation cache on the warm machine: a run resumed or evaluated in a later call compiles
# nothing it compiled there before.
CACHED="env JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache"
ab_tree() {  # /tmp/ab: this tree with its $2/ (envs or agents) replaced by $1/$2, for an A/B
  rm -rf /tmp/ab && mkdir -p /tmp/ab && cp -r benchmarks mjx_parkour envs agents configs /tmp/ab/
  rm -rf /tmp/ab/$2 && cp -r $1/$2 /tmp/ab/
}
has() { [[ " ${PHASES:-env tt} " == *" $1 "* ]]; }
if has env; then
  if [ -n "${ENV_TRACE:-}" ]; then  # first: where the default env's time goes, by source
    rm -rf /tmp/env_trace
    timeout ${ENV_TRACE_S:-150} python3 benchmarks/env_throughput.py --envs ${ENV_SIZES:-8192} --variants none \
        --trace /tmp/env_trace 2>&1 | quiet > /tmp/env_trace.log
    f=$(find /tmp/env_trace -name perfetto_trace.json.gz 2>/dev/null | head -n 1)
    if [ -n "$f" ]; then
      python3 benchmarks/trace_summary.py "$f" /tmp/env_trace/env_hlo.txt --top ${ENV_TRACE_TOP:-40} \
          --note "env_throughput.py --trace at ${ENV_SIZES:-8192} envs, 2 rollouts of 10 steps" \
          --out $OUT/env_trace.jsonl 2>&1 | quiet >> /tmp/env_trace.log
      cp "$f" $OUT/env_perfetto_trace.json.gz && gzip -c /tmp/env_trace/env_hlo.txt > $OUT/env_hlo.txt.gz
    fi
  fi
  timeout ${ENV_S:-240} python3 benchmarks/env_throughput.py --envs ${ENV_SIZES:-8192} ${PEER---peer} \
      --variants default ${VARIANTS-feet_trunk no_legs trunk_spheres feet all_slots max24 physics} \
      --out $OUT/env_throughput.jsonl 2>&1 | quiet > /tmp/env.log
  for d in ${ENV_AB:-}; do  # the default env under another commit's envs/ (an A/B each)
    ab_tree "$d" envs
    (cd /tmp/ab && MJX_PARKOUR_COMMIT=$(cat $OLDPWD/$d/COMMIT) timeout ${ENV_AB_S:-120} \
      python3 benchmarks/env_throughput.py --envs ${ENV_SIZES:-8192} --out $OUT/env_throughput_ab.jsonl 2>&1 | quiet >> /tmp/env_ab.log)
  done
fi
if has tt; then
  # The references (raw env, Brax) first, in a process of their own so that the configs'
  # process peak memory is theirs; then the configs in the order given.
  timeout ${TT_S:-540} bash -c "python3 benchmarks/train_throughput.py --configs --envs ${TT_ENVS:-8192 2048} \
      ${RAW---raw} ${BRAX---brax} --out $OUT/train_throughput.jsonl; python3 benchmarks/train_throughput.py \
      --configs ${TT_CONFIGS-baseline_modified moe_dense} --envs ${TT_ENVS:-8192 2048} --iterations 2 \
      ${SPLIT+--split} --out $OUT/train_throughput.jsonl" 2>&1 | quiet > /tmp/tt.log
  IFS=';' read -ra xla_sets <<< "${TT_XLA:-}"
  for f in "${xla_sets[@]}"; do
    XLA_FLAGS="$f" timeout ${TT_XLA_S:-240} python3 benchmarks/train_throughput.py \
        --configs ${TT_XLA_CONFIGS:-${TT_CONFIGS-baseline_modified moe_dense}} --envs ${TT_ENVS:-8192 2048} \
        --iterations 2 ${RAW---raw} --out $OUT/train_throughput_xla.jsonl 2>&1 | quiet >> /tmp/tt.log
  done
fi
if has prof; then
  configs=${PROF_CONFIGS:-baseline_modified moe_dense}
  prof_args="--envs ${PROF_ENVS:-8192} --precisions ${PROF_PRECISIONS:-default F32_F32_F32 BF16_BF16_F32}"
  timeout ${PROF_S:-200} python3 benchmarks/update_profile.py --configs $configs $prof_args ${PARTS---parts} \
      ${TRACE---trace /tmp/trace} --out $OUT/update_profile.jsonl 2>&1 | quiet > /tmp/prof.log
  f=$(find /tmp/trace -name perfetto_trace.json.gz 2>/dev/null | head -n 1)
  [ -n "$f" ] && cp "$f" $OUT/ && gzip -c /tmp/trace/update_hlo.txt > $OUT/update_hlo.txt.gz
  IFS=';' read -ra xla_sets <<< "${XLA_AB:-}"
  for f in "${xla_sets[@]}"; do  # the same rows under other XLA flags
    XLA_FLAGS="$f" timeout ${PROF_AB_S:-120} python3 benchmarks/update_profile.py --configs ${PROF_AB_CONFIGS:-$configs} \
        $prof_args --no-flops --out $OUT/update_profile_xla.jsonl 2>&1 | quiet >> /tmp/prof_ab.log
  done
  for d in ${PROF_AB:-}; do  # the same rows under another commit's agents/ (an A/B each)
    ab_tree "$d" agents
    (cd /tmp/ab && MJX_PARKOUR_COMMIT=$(cat $OLDPWD/$d/COMMIT) \
      timeout ${PROF_AB_S:-120} python3 benchmarks/update_profile.py --configs ${PROF_AB_CONFIGS:-$configs} $prof_args \
      --no-flops --out $OUT/update_profile_ab.jsonl 2>&1 | quiet >> /tmp/prof_ab.log)
  done
fi
unpack_states() {  # the carried parts into /tmp/states/<run>/, once; fails while they are not whole
  ls /tmp/state_parts/state.tgz.part-* > /dev/null 2>&1 && [ ! -d /tmp/states ] || return 0
  rm -rf /tmp/states.tmp && mkdir -p /tmp/states.tmp
  if cat /tmp/state_parts/state.tgz.part-* | tar xz -C /tmp/states.tmp; then mv /tmp/states.tmp /tmp/states; return 0; fi
  echo "learn: the state parts here ($(ls /tmp/state_parts | tr '\n' ' ')) are not a whole tar: carry the rest (PHASES=none)"
  return 1
}
if has learn && ! unpack_states > /tmp/learn.log 2>&1; then
  cat /tmp/learn.log
elif has learn; then
  export XLA_PYTHON_CLIENT_MEM_FRACTION=${LEARN_MEM:-0.3}
  names=
  for r in ${LEARN_RUNS:-baseline_modified moe_dense baseline_modified:feet_trunk}; do
    c=${r%%:*}; v=${r#"$c"}; v=${v#:}; name=$c${v:+_$v}; names="$names $name"
    case $v in  # a variant's overrides
      feet_trunk) extra="env.robot.trunk_shape=spheres env.robot.leg_collisions=false" ;;
      bf16) extra="network.activation_dtype=bfloat16" ;;
      *) extra= ;;
    esac
    start="config=$c run_dir=/tmp/runs/$name $extra ${TRAIN_ARGS:-}"
    # A portable state carried in goes on at its iteration; this machine's own run resumes.
    [ -f /tmp/states/$name/training_state.json ] && start="continue_from=/tmp/states/$name run_dir=/tmp/runs/$name ${TRAIN_ARGS:-}"
    [ -d /tmp/runs/$name/checkpoints ] && start="resume=/tmp/runs/$name"  # a later call continues
    timeout -s INT ${TRAIN_S:-300} $CACHED python3 -m mjx_parkour.train $start checkpoint_every=20 \
        num_iterations=100000 > /tmp/train_$name.log 2>&1 &
  done
  wait
  if [ -n "${STATE:-}" ]; then  # each run's portable state, its metrics inside, in 15 MiB parts
    rm -rf /tmp/state_out
    for n in $names; do
      python3 -m mjx_parkour.export checkpoint=/tmp/runs/$n out=/tmp/state_out/$n training=true > /tmp/export_$n.log 2>&1
    done
    tar czf - -C /tmp/state_out . | split -b 15M - $OUT/state.tgz.part-
  else
    for n in $names; do cp /tmp/runs/$n/metrics.jsonl $OUT/${n}_metrics.jsonl; done
  fi
  if [ -n "${TAR:-}" ]; then  # each run's latest params (mjx_parkour.export), in 15 MiB parts
    rm -rf /tmp/export  # export wants an empty out=; a later call exports its newer step
    for n in $names; do  # side by side: each is mostly a process's start
      python3 -m mjx_parkour.export checkpoint=/tmp/runs/$n out=/tmp/export/$n > /tmp/export_$n.log 2>&1 &
    done
    wait
    tar czf - -C /tmp/export . | split -b 15M - $OUT/agents.tgz.part-
  fi
  python3 benchmarks/learning_summary.py $(for n in $names; do echo /tmp/runs/$n; done) \
      --note "TRAIN_S=${TRAIN_S:-300} ${TRAIN_ARGS:-}, the runs side by side on one GPU" --out $OUT/learning.jsonl > /dev/null 2>&1
  for n in $names; do  # active contacts under each trained policy (PROFILE_S=0 skips them)
    [ "${PROFILE_S:-90}" -gt 0 ] || break
    timeout ${PROFILE_S:-90} python3 benchmarks/contact_profile.py --envs 256 --steps 250 --checkpoint /tmp/runs/$n \
        --out $OUT/contact_profile.jsonl > /tmp/profile_$n.log 2>&1
  done
fi
if has eval; then
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.3
  runs=${STAT_CONFIGS:-$(ls /tmp/runs 2>/dev/null)}
  for c in $runs; do  # one at a time: run_s is the 1024 x 75 s timing
    timeout ${EVAL_S:-150} $CACHED python3 -m mjx_parkour.evaluate checkpoint=/tmp/runs/$c protocol=statistical \
        out=$OUT/rocky_field.jsonl > /tmp/eval_${c}_stat.log 2>&1
    timeout ${EVAL_S:-150} $CACHED python3 -m mjx_parkour.evaluate checkpoint=/tmp/runs/$c benchmark=training_terrains \
        protocol=statistical out=$OUT/training_terrains.jsonl > /tmp/eval_${c}_tt.log 2>&1
  done
  # 10 robots x 3750 sequential policy steps are latency-bound: run side by side (not timings).
  for c in ${REPORT_CONFIGS-baseline_modified moe_dense}; do
    timeout ${REPORT_S:-200} $CACHED python3 -m mjx_parkour.evaluate checkpoint=/tmp/runs/$c protocol=report \
        out=$OUT/rocky_field.jsonl > /tmp/eval_${c}.log 2>&1 &
  done
  wait
fi
if has distill; then
  if [ -n "${DEPTH-1}" ]; then  # DEPTH= skips the frames/s rows
    timeout ${DEPTH_S:-240} python3 benchmarks/depth_throughput.py --envs ${DEPTH_ENVS:-1024 8192} --unroll ${DEPTH_UNROLL:-1 4} \
        --distill-configs ${DISTILL_TT_CONFIGS-baseline_modified moe_dense} --distill-envs ${DISTILL_TT_ENVS:-1024} --phase1 \
        --out $OUT/depth_throughput.jsonl 2>&1 | quiet > /tmp/depth.log
  fi
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.45
  for c in ${STUDENTS-baseline_modified moe_dense}; do  # STUDENTS= trains none
    if [ -f /tmp/distill/$c/config.json ]; then  # an earlier call's student on this warm machine
      start="resume=/tmp/distill/$c"
    else
      t=/tmp/runs/$c; [ -d $t ] || t=/tmp/teachers/$c  # this machine's run, else a carried export
      [ -d $t ] || { echo "no /tmp/runs/$c nor .teachers/ with $c: run the learn phase first" >> /tmp/depth.log; continue; }
      start="config=distill_depth teacher=$t run_dir=/tmp/distill/$c name=distill_$c"
    fi
    timeout -s INT ${DISTILL_S:-240} $CACHED python3 -m mjx_parkour.distill $start checkpoint_every=10 \
        num_iterations=100000 ${DISTILL_ARGS:-} >> /tmp/distill_$c.log 2>&1 &
  done
  wait
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.3
  for c in ${STUDENTS-baseline_modified moe_dense}; do  # each on the rocky field, its teacher beside
    [ -f /tmp/distill/$c/metrics.jsonl ] || continue
    cp /tmp/distill/$c/metrics.jsonl $OUT/distill_${c}_metrics.jsonl
    timeout ${STUDENT_EVAL_S:-200} $CACHED python3 -m mjx_parkour.evaluate checkpoint=/tmp/distill/$c with_teacher=true \
        protocol=statistical ${STUDENT_EVAL_ARGS:-} out=$OUT/rocky_student_$c.jsonl > /tmp/eval_student_$c.log 2>&1 &
  done
  wait  # side by side (their run_s is then no timing); one file each, so no two write at once
fi
if has resume; then
  for f in "" "--xla_gpu_deterministic_ops=true"; do  # the second: the iteration must be bitwise equal
    XLA_FLAGS="$f" timeout ${RESUME_S:-420} python3 benchmarks/resume_check.py --config ${RESUME_CONFIG:-smoke} \
        --iterations ${RESUME_N:-4} --out $OUT/resume_check.jsonl 2>&1 | quiet >> /tmp/resume.log
  done
fi
if has seeds; then
  export XLA_PYTHON_CLIENT_MEM_FRACTION=${SEEDS_MEM:-0.95}
  timeout ${SEEDS_S:-560} python3 benchmarks/seeds_throughput.py --configs ${SEEDS_CONFIGS:-baseline_modified moe_dense} \
      --layouts ${SEEDS_LAYOUTS:-1x8192 4x2048 16x2048} --iterations 2 --timeout-s ${SEEDS_LAYOUT_S:-240} \
      --out $OUT/seeds_throughput.jsonl 2>&1 | quiet > /tmp/seeds.log
fi
if has seeds_learn; then
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.45
  seed_runs=${SEEDS_RUNS:-baseline_modified moe_dense}
  for c in $seed_runs; do
    start="config=$c run_dir=/tmp/seed_runs/$c num_seeds=${SEEDS_N:-4} env.num_envs=2048"
    [ -d /tmp/seed_runs/$c/checkpoints ] && start="resume=/tmp/seed_runs/$c"  # a later call continues
    timeout -s INT ${SEEDS_TRAIN_S:-480} $CACHED python3 -m mjx_parkour.train $start checkpoint_every=20 \
        num_iterations=100000 > /tmp/seeds_train_$c.log 2>&1 &
  done
  wait
  for c in $seed_runs; do cp /tmp/seed_runs/$c/metrics.jsonl $OUT/seeds_${c}_metrics.jsonl; done
  python3 benchmarks/learning_summary.py $(for c in $seed_runs; do echo /tmp/seed_runs/$c; done) \
      --note "SEEDS_TRAIN_S=${SEEDS_TRAIN_S:-480}, num_seeds=${SEEDS_N:-4} x 2048 envs, the runs side by side on one GPU" \
      --out $OUT/seeds_learning.jsonl > /dev/null 2>> /tmp/seeds_summary.log
  python3 -m mjx_parkour.plot $(for c in $seed_runs; do echo /tmp/seed_runs/$c; done) out=$OUT/seeds_learning.png \
      >> /tmp/seeds_summary.log 2>&1
fi
if has warp; then
  read -r wname wsum < /tmp/warp_parts/MANIFEST 2>/dev/null || wname=
  if [ -n "$wname" ] && cat /tmp/warp_parts/part-* > /tmp/$wname && echo "$wsum  /tmp/$wname" | sha256sum -c --quiet; then
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site /tmp/$wname
    # The rows of known length first (the peer's engines beside ours, our physics under each,
    # warp_check), then Brax PPO on each engine, whose time under Warp is not known yet.
    timeout ${WARP_S:-480} bash -c "python3 benchmarks/env_throughput.py --envs ${WARP_ENVS:-8192} --peer \
        --peer-impl ${WARP_IMPLS:-warp-quiet warp jax} --out $OUT/warp_peer.jsonl; python3 benchmarks/env_throughput.py \
        --envs ${WARP_ENVS:-8192} --variant-envs ${WARP_ENVS:-8192} --variants physics_warp physics \
        --out $OUT/warp_peer.jsonl; python3 benchmarks/warp_check.py --envs 256 \
        --out $OUT/warp_check.jsonl; python3 benchmarks/train_throughput.py --configs \
        --envs ${WARP_ENVS:-8192} --brax --brax-impl ${WARP_IMPLS:-warp-quiet warp jax} --brax-envs ${WARP_ENVS:-8192} \
        --out $OUT/warp_peer.jsonl" 2>&1 | quiet > /tmp/warp.log
  else
    echo "warp: a part is missing or the sum differs; here: $(ls /tmp/warp_parts 2>/dev/null)" > /tmp/warp.log
  fi
fi
for f in /tmp/learn.log /tmp/warp.log /tmp/env_trace.log /tmp/env.log /tmp/env_ab.log /tmp/tt.log /tmp/prof.log /tmp/prof_ab.log /tmp/train_*.log /tmp/export_*.log /tmp/eval_*.log /tmp/profile_*.log /tmp/depth.log /tmp/distill_*.log /tmp/resume.log /tmp/seeds.log /tmp/seeds_train_*.log /tmp/seeds_summary.log; do [ -f "$f" ] || continue; echo "== $f"; quiet < $f | tail -n 25; done > $OUT/logs.txt
tail -n 3 /tmp/train_*.log /tmp/seeds_train_*.log 2>/dev/null; cut -c1-400 $OUT/*.jsonl | grep -v '"iteration"' | head -30
