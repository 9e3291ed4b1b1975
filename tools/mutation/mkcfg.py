import sys
T, C, R, U = "tests/test_train.py", "tests/test_constrained.py", "tests/test_random_calls.py", "tests/test_ux.py"
def D(case): return f"'{C}::test_default_settings_reach_the_reference[{case}]'"
first = sys.argv[1:]  # the "after" run: new tests first (-x stops at the first failure)
CMD = {
 "_common": [f"{T}::test_train_rejects_bad_arguments", f"{R}::test_bad_training_arguments",
   f"{R}::test_gamma_one_train_is_refused_by_name", f"{T}::test_callback_sees_records_and_can_stop",
   f"{T}::test_train_api_and_thread_independence", f"{T}::test_shaped_training_reports_the_original_model",
   f"{U}::test_train_result_repr_shows_the_final_record", f"{U}::test_to_pandas_is_the_history",
   f"{U}::test_to_pandas_without_pandas_says_how_to_get_it",
   f"{T}::test_budget_zero_reaches_the_occupancy_lp_optimum", D("rcpg-dense, budget 0.2, K=2")],
 "rcpg": [f"{T}::test_train_rejects_bad_arguments", f"{R}::test_bad_training_arguments",
   f"{T}::test_monte_carlo_gradient_is_unbiased", f"{T}::test_score_sum_matches_explicit_loop",
   f"{T}::test_train_api_and_thread_independence", f"{T}::test_budget_zero_reaches_the_occupancy_lp_optimum",
   f"{T}::test_rcpg_meets_the_robust_constraint_where_cpg_fails",
   f"{T}::test_shared_lagrangian_worst_case_can_miss_the_robust_constraint",
   f"{T}::test_rcpg_improves_the_lagrangian_with_monte_carlo_gradients", D("rcpg-dense, budget 0.2, K=2")],
 "epirc": [f"{R}::test_bad_training_arguments", f"{R}::test_epirc_takes_numpy_scalars",
   "'tests/test_train.py::test_train_api_and_thread_independence[epirc]'",
   f"{C}::test_epirc_reaches_the_lp_optimum_at_budget_zero",
   f"{C}::test_epirc_escapes_the_shared_lagrangian_trap", D("epirc-dense, budget 0.2, K=2")],
 "rcac": [f"{R}::test_bad_training_arguments", "'tests/test_train.py::test_train_api_and_thread_independence[rcac]'",
   f"{T}::test_rcac_critic_learns_the_robust_value_of_a_frozen_policy", f"{T}::test_rcac_learns_a_better_policy",
   D("rcac-dense, budget 0.2, K=2")],
 "lrcpg": [f"{R}::test_bad_training_arguments", "'tests/test_train.py::test_train_api_and_thread_independence[lrcpg]'",
   f"{T}::test_goal_lyapunov_and_descent_check", f"{T}::test_lrcpg_meets_the_stability_constraint",
   f"{T}::test_stability_constraint_value_telescopes", f"{C}::test_lrcpg_defaults_reach_the_stability_constrained_optimum"],
 "__init__": [f"{T}::test_train_rejects_bad_arguments", f"{R}::test_bad_training_arguments",
   f"{R}::test_gamma_one_train_is_refused_by_name", "tests/test_scenario.py::test_rectangular_algorithms_are_refused",
   "tests/test_scenario.py::test_monte_carlo_gradients_and_shaping_are_refused",
   "tests/test_scenario.py::test_baselines_train_on_a_scenario_set", f"{T}::test_train_api_and_thread_independence",
   f"{T}::test_shaped_training_reports_the_original_model", f"{T}::test_lrcpg_meets_the_stability_constraint"],
}
for f, tests in CMD.items():
    cmd = "python -m pytest -x -q -p no:cacheprovider " + " ".join(first + tests)
    open(f"cr_{f}.toml", "w").write(f'''[cosmic-ray]
module-path = "python/rcmdp/algorithms/{f}.py"
timeout = 150.0
excluded-modules = []
test-command = "{cmd}"
[cosmic-ray.distributor]
name = "local"
''')
    open(f"cmd_{f}.sh", "w").write(cmd + "\n")
