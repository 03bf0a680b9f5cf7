PY ?= python

pytest:
	OMP_NUM_THREADS=1 $(PY) -m pytest -v -n 2 --dist loadfile --no-loadscope-reorder --durations=15

pytest-fast:
	OMP_NUM_THREADS=1 $(PY) -m pytest -m "not slow" --durations=15

type:
	mypy sb3_diffsubgoal

lint:
	ruff check sb3_diffsubgoal tests benchmarks

format:
	ruff format sb3_diffsubgoal tests benchmarks
	ruff check --fix sb3_diffsubgoal tests benchmarks

benchmark-tables:
	$(PY) benchmarks/report.py --write

ci-guards:
	PY=$(PY) bash .ci/check_test_count.sh
	PY=$(PY) bash .ci/check_wheel.sh

commit-checks: lint type pytest ci-guards

# Mutation testing of the method's core (not in CI; see docs/testing.md). The files and the tests are set in
# pyproject.toml [tool.mutmut]; the run is limited to the mutants of the core functions below (constructors,
# argument checks and the pretraining log loop are left out, and of diffsubgoal.py only the training step).
MUTMUT ?= mutmut
M_PKG = sb3_diffsubgoal
MUTATION_CORE = $(M_PKG).diffsubgoal.losses.x_* $(M_PKG).subgoals.value.x_* $(M_PKG).subgoals.diffusion.x_* \
	$(M_PKG).subgoals.diffusion.xǁDiffusionSubgoalPolicyǁ* \
	$(foreach f,forward value,$(M_PKG).subgoals.value.xǁGoalValueNetworkǁ$(f)) \
	$(foreach f,_to_torch fit_normalizers train_value train_subgoal train_step,$(M_PKG).subgoals.trainer.xǁSubgoalTrainerǁ$(f)) \
	$(foreach f,states _reserve add_trajectory sample_*,$(M_PKG).common.trajectories.xǁTrajectoryStoreǁ$(f)) \
	$(foreach f,add _copy_episode_to_trajectories _sample_goals _get_* sample _sample_* _with_goal_reached_rewards \
		goal_reached add_trajectories,$(M_PKG).common.buffers.xǁDiffSubgoalHerReplayBufferǁ$(f)) \
	$(foreach f,train _train_subgoal_models _store_transition,$(M_PKG).diffsubgoal.diffsubgoal.xǁDiffSubgoalǁ$(f)) \
	$(foreach f,_train_low_level _policy_actions _guidance_observations _entropy_coef guidance_coef _intrinsic_reward*,\
		$(M_PKG).diffsubgoal.guided_sac.xǁGuidedSACǁ$(f))
MUTATION_PATTERNS = $(foreach f,$(MUTATION_CORE),'$(f)__mutmut_*')

mutation:
	OMP_NUM_THREADS=1 nice -n 19 $(MUTMUT) run --max-children 1 $(MUTATION_PATTERNS)
	$(MUTMUT) results

.PHONY: pytest pytest-fast type lint format benchmark-tables ci-guards commit-checks mutation
