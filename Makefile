# hoi: two commands on a fresh machine.
#   make demo   install everything (venv, Python packages, system library) and run `hoi demo`
#   make test   install everything and run ruff + the test suite
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.hoi-installed
# Two cores: keep BLAS/OpenMP/numba/torch from oversubscribing them.
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= 1
export NUMBA_NUM_THREADS ?= 2
export MPLBACKEND ?= Agg

.PHONY: install demo test lint bench bench-unrecorded clean

$(STAMP): pyproject.toml
	@bash scripts/system-deps.sh
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first, pinned to the CPU build on disk, so nothing pulls a CUDA build.
	$(PY) -m pip install -q "torch==2.13.0"
	$(PY) -m pip install -q -e ".[dev]"
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/hoi demo

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -p no:cacheprovider -n 2 --dist loadfile

# make bench: every benchmark whose figures README.md quotes from benchmarks/results/*.json (each
# file records commit, machine, command line and seeds), with the README's command lines, then
# the test that the README's figures equal those files. CPU hours on 2 cores (model_load and the
# leave-one-user-out seeds dominate). bench-unrecorded: benchmarks that write no results file yet
# (their README figures are marked bench-stale).
LOUO_MODELS := hhmm,hybrid,dbn,svm,flat_hmm,hybrid_gb,tcn,hybrid_tcn
LOUO_SEEDS  := 101 102 103 104 105
BENCH_TMP   := bench-out
# reported corpus seeds of activity_accuracy, perception_calibration and synth_corpus (never used
# while developing; development seeds: docs/evaluation.md "Seeds")
ACC_SEEDS   := 201,202,203,204,205
comma := ,
space := $(subst ,, )

bench: $(STAMP)
	$(PY) benchmarks/hhmm_speed.py
	$(PY) benchmarks/online_filter.py --frames 1500 --repeat 5
	$(PY) benchmarks/model_load.py --frames 100000 --repeat 3
	$(PY) benchmarks/real_scenes.py
	$(PY) benchmarks/mobility.py --seeds 41 42 43 44 45
	$(PY) benchmarks/retarget.py --demos 40 --seed 6201                         # retarget_seed6201.json
	$(PY) benchmarks/retarget.py --demos 40 --seed 6202                         # retarget_seed6202.json
	$(PY) benchmarks/retarget.py --demos 40 --seed 6103 --suffix _pass5         # retarget_seed6103_pass5.json
	$(PY) benchmarks/retarget_physics.py --seed 6201                            # retarget_physics_seed6201.json
	$(PY) benchmarks/retarget_physics.py --seed 6202                            # retarget_physics_seed6202.json
	$(PY) benchmarks/retarget_physics.py --seed 6103 --suffix _pass5            # retarget_physics_seed6103_pass5.json
	$(PY) benchmarks/retarget_physics.py --seed 6301                            # retarget_physics_seed6301.json
	$(PY) benchmarks/retarget_physics.py --seed 6302                            # retarget_physics_seed6302.json
	$(PY) benchmarks/retarget_physics.py --seed 6202 --suffix _pass6            # retarget_physics_seed6202_pass6.json
	$(PY) benchmarks/retarget_physics.py --seed 6401                            # retarget_physics_seed6401.json
	$(PY) benchmarks/retarget_physics.py --seed 6402                            # retarget_physics_seed6402.json
	$(PY) benchmarks/retarget.py --demos 40 --seed 6401                         # retarget_seed6401.json
	$(PY) benchmarks/activity_accuracy.py --quick --seeds $(ACC_SEEDS) --out $(BENCH_TMP)/aa_quick  # activity_accuracy_quick.json
	$(PY) benchmarks/activity_accuracy.py --seeds $(ACC_SEEDS) --out $(BENCH_TMP)/aa_full  # activity_accuracy.json (10 training sets per rate)
	$(PY) benchmarks/activity_accuracy.py --seeds $(ACC_SEEDS) --train-sets 3 --out $(BENCH_TMP)/aa_sets3  # activity_accuracy_sets3.json
	$(PY) benchmarks/perception_calibration.py --seeds $(ACC_SEEDS) --views 10   # perception_calibration.json
	$(PY) benchmarks/render_speed.py --seed 201                                  # render_speed.json
	$(PY) benchmarks/synth_corpus.py --seeds $(ACC_SEEDS)                         # synth_corpus.json
	$(PY) benchmarks/pipeline_memory.py --frames 8,16,32                          # pipeline_memory.json
	$(PY) benchmarks/tracking.py --sessions 3 --stride 2 --seed 9806 --no-real --result-name tracking_s5_seed9806
	$(PY) benchmarks/tracking_noise.py --sessions 6 --stride 3 --seed 9501        # tracking_noise.json
	for s in $(LOUO_SEEDS); do \
	  $(PY) benchmarks/activity_louo.py --quick --seeds $$s --models $(LOUO_MODELS) \
	    --out-dir $(BENCH_TMP)/louo_$$s || exit 1; done
	$(PY) benchmarks/louo_combine.py $(foreach s,$(LOUO_SEEDS),$(BENCH_TMP)/louo_$(s)/activity_louo_quick.json) \
	  --name activity_louo_quick_seeds
	$(PY) benchmarks/online_decoders.py --seeds $(subst $(space),$(comma),$(LOUO_SEEDS)) --models hhmm \
	  --plot docs/figures/online_decoders_seed101.png
	$(PY) benchmarks/online_decoders.py --seeds $(subst $(space),$(comma),$(LOUO_SEEDS)) --models hybrid_tcn \
	  --name activity_louo_quick_online_hybrid_tcn
	$(PY) benchmarks/online_decoders.py --seeds $(subst $(space),$(comma),$(LOUO_SEEDS)) --gaussian-condition adl_ap \
	  --name activity_louo_quick_online_adl_ap
	$(PY) benchmarks/online_decoders.py --seeds $(subst $(space),$(comma),$(LOUO_SEEDS)) --models oracle_ap \
	  --name activity_louo_quick_online_oracle_ap
	$(PY) -m pytest -q -p no:cacheprovider tests/test_readme_figures.py

bench-unrecorded: $(STAMP)
	$(PY) benchmarks/tracking.py --sessions 6 --frames 40 --budgets 16x10,32x15,64x25,64x25n --seed 9201
	$(PY) benchmarks/retarget.py --demos 40 --seed 0

clean:
	rm -rf $(VENV) hoi-demo .pytest_cache .ruff_cache $(BENCH_TMP)
