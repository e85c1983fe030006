"""Where the stages read and write, relative to the repository root: the deps and outs of dvc.yaml, named once
for the stage scripts in stages/ (tests/pipeline_dag/test_paths.py checks that dvc.yaml lists each of them).
A critic's own paths (models/<short>, its train report and curves) are in its entry of
pipeline.critics.base.CRITICS."""

# build_episodes, build_test_episodes
EPISODES = "data/episodes"  # train, validation
TEST_EPISODES = "data/test_episodes"  # in_distribution, novel_scenes, novel_tasks
EPISODES_METRICS = "reports/episodes_metrics.json"
TEST_EPISODES_METRICS = "reports/test_episodes_metrics.json"

# train_planner, train_program_writer
PLANNER = "models/planner"
PLANNER_META = f"{PLANNER}/planner_meta.json"
PLANNER_TRAIN = "reports/planner_train.json"
PROGRAM_WRITER = "models/program_writer"
PROGRAM_WRITER_TRAIN = "reports/program_writer_train.json"

# synthesize, synthesize_test
CRITIC_DATA = "data/critic_data"
CRITIC_TEST_DATA = "data/critic_test_data"
SYNTHESIS_STATS = "reports/synthesis_stats.json"
SYNTHESIS_TEST_STATS = "reports/synthesis_test_stats.json"

# evaluate_critics
CRITIC_METRICS = "reports/critic_metrics.json"

# tune
TUNING_RECORDS = "data/records/tuning"
TUNING = "reports/tuning.json"
SR_VS_TAU = "reports/plots/sr_vs_tau.csv"

# evaluate: the main methods' records and the ablations' apart
MAIN_RECORDS = "data/records/main"
ABLATION_RECORDS = "data/records/ablations"

# report: its tables, plots and metrics go under REPORTS
REPORTS = "reports"
