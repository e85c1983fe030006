# The DAG behind Tables 2 and 3. Each stage runs a Prefect flow through a thin script in stages/.
# A stage's deps are its script, every pipeline/ module it imports (tests/pipeline_dag/test_stage_deps.py
# follows the imports) and its inputs; its params are the keys it reads. The test side (build_test_episodes,
# synthesize_test, evaluate, report) hangs off episodes.test_seed, so a fresh test draw retrains nothing.
stages:
  build_episodes:
    cmd: python stages/build_episodes.py
    deps:
      - stages/build_episodes.py
      - &config pipeline/config.py
      - &io pipeline/io.py
      - &orchestration pipeline/orchestration.py
      - &provenance pipeline/provenance.py
      - &paths pipeline/paths.py
      - &env pipeline/env
      - &tasks pipeline/tasks
    params:
      - episodes.seed
      - episodes.apartment_dir
      - episodes.held_out_apartments
      - episodes.n_train
      - episodes.n_validation
      - episodes.min_predicates
      - episodes.max_predicates
      - episodes.max_count
      - episodes.distractors
      - episodes.held_out_destination_fraction
      - episodes.held_out_pair_fraction
      - episodes.max_generation_attempts
      - episodes.shortest_plan_episodes
      - episodes.shortest_plan_budget
    outs:
      - data/episodes
    metrics:
      - reports/episodes_metrics.json:
          cache: false

  build_test_episodes:
    cmd: python stages/build_test_episodes.py
    deps:
      - stages/build_test_episodes.py
      - *config
      - *io
      - *orchestration
      - *provenance
      - *paths
      - *env
      - *tasks
      - data/episodes
    params:
      - episodes
    outs:
      - data/test_episodes
    metrics:
      - reports/test_episodes_metrics.json:
          cache: false

  train_planner:
    cmd: python stages/train_planner.py
    deps:
      - stages/train_planner.py
      - *config
      - *io
      - *orchestration
      - *provenance
      - *paths
      - *env
      - *tasks
      - &text pipeline/text.py
      - &stop pipeline/stop.py
      - &planner_base pipeline/planners/base.py
      - &planner_local pipeline/planners/local.py
      - &planner_beam pipeline/planners/beam.py
      - &reproducibility pipeline/reproducibility.py
      - pipeline/planners/flow.py
      - &dagger pipeline/planners/dagger.py
      - &agent_base pipeline/agents/base.py
      - &agent_lid pipeline/agents/lid.py
      - &rollout pipeline/agents/rollout.py
      - &visits pipeline/agents/visits.py
      - &records pipeline/records.py
      - data/episodes
    params:
      - planner.local
      - planner.num_candidates
      - evaluation.max_steps
      - evaluation.steps_per_expert_step
    outs:
      - models/planner
    metrics:
      - reports/planner_train.json:
          cache: false

  train_program_writer:  # ProgPrompt's and Tree-Planner's programs under the local backend
    cmd: python stages/train_program_writer.py
    deps:
      - stages/train_program_writer.py
      - *config
      - *io
      - *orchestration
      - *provenance
      - *paths
      - *env
      - *tasks
      - *text
      - *stop
      - *planner_base
      - *planner_local
      - *planner_beam
      - *reproducibility
      - pipeline/planners/program_writer_flow.py
      - pipeline/planners/program_writer.py
      - pipeline/agents/program_executor.py
      - data/episodes
      - models/planner
    params:
      - planner.program_writer
    outs:
      - models/program_writer
    metrics:
      - reports/program_writer_train.json:
          cache: false

  synthesize:
    cmd: python stages/synthesize.py train
    deps: &synth_deps
      - stages/synthesize.py
      - *config
      - *io
      - *orchestration
      - *provenance
      - *paths
      - *env
      - *tasks
      - *text
      - *stop
      - *planner_base
      - *planner_local
      - *planner_beam
      - *reproducibility
      - &critics pipeline/critics
      - *dagger
      - *agent_base
      - *agent_lid
      - *rollout
      - *visits
      - *records
      - models/planner
      - data/episodes
    params:
      - synthesis
    outs:
      - data/critic_data
    metrics:
      - reports/synthesis_stats.json:
          cache: false

  synthesize_test:
    cmd: python stages/synthesize.py test
    deps:
      - stages/synthesize.py
      - *config
      - *io
      - *orchestration
      - *provenance
      - *paths
      - *env
      - *tasks
      - *text
      - *stop
      - *planner_base
      - *planner_local
      - *planner_beam
      - *reproducibility
      - *critics
      - *dagger
      - *agent_base
      - *agent_lid
      - *rollout
      - *visits
      - *records
      - models/planner
      - data/test_episodes
    params:
      - synthesis
    outs:
      - data/critic_test_data
    metrics:
      - reports/synthesis_test_stats.json:
          cache: false

  train_critic:  # one stage per critic of pipeline/critics/base.py's CRITICS: train_critic@cf, @cq, @dgap
    foreach:  # <short>: the critic's name (the script's argument) and its params section
      cf:
        critic: feasibility
        params: critics.feasibility
      cq:
        critic: quality
        params: critics.quality
      dgap:
        critic: dgap
        params: critics.dgap
    do:
      cmd: python stages/train_critic.py ${item.critic}
      deps:
        - stages/train_critic.py
        - *config
        - *io
        - *orchestration
        - *provenance
        - *paths
        - *env
        - *tasks
        - *text
        - *stop
        - *planner_base
        - *planner_local
        - *planner_beam
        - *reproducibility
        - *critics
        - *dagger
        - *agent_base
        - *agent_lid
        - *rollout
        - *visits
        - *records
        - data/critic_data
      params:
        - ${item.params}
        - critics.preset
        - critics.table1_backbone
      outs:
        - models/${key}
      metrics:
        - reports/critic_${key}_train.json:
            cache: false
        - reports/training/${key}/metrics.json:  # dvclive's layout: the last logged values
            cache: false
      plots:
        - reports/training/${key}/plots/metrics:  # dvclive's layout: train/ and eval/<metric>.tsv per logged step
            cache: false
            x: step

  evaluate_critics:
    cmd: python stages/evaluate_critics.py
    deps:
      - stages/evaluate_critics.py
      - *config
      - *io
      - *orchestration
      - *provenance
      - *paths
      - *env
      - *tasks
      - *text
      - *stop
      - *planner_base
      - *planner_local
      - *planner_beam
      - *reproducibility
      - *critics
      - *dagger
      - *agent_base
      - *agent_lid
      - *rollout
      - *visits
      - *records
      - metrics
      - data/critic_data
      - data/critic_test_data
      - models/cf
      - models/cq
      - models/dgap
    params:
      - critics.scoring
    metrics:
      - reports/critic_metrics.json:
          cache: false

  tune:
    cmd: python stages/tune.py
    deps:
      - stages/tune.py
      - *config
      - *io
      - *orchestration
      - *provenance
      - *paths
      - *env
      - &episode pipeline/tasks/episode.py
      - &replay pipeline/tasks/replay.py
      - *text
      - *stop
      - &planners pipeline/planners
      - *reproducibility
      - pipeline/agents
      - &evaluation pipeline/evaluation
      - *records
      - &critic_base pipeline/critics/base.py
      - &metric_modules pipeline/critics/metric_modules.py
      - &critic_encoding pipeline/critics/encoding.py
      - &critic_network pipeline/critics/network.py
      - &layer_cache pipeline/critics/layer_cache.py
      - &scorer pipeline/critics/scorer.py
      - &quantization pipeline/critics/quantization.py
      - &oracle pipeline/critics/oracle.py
      - &expert_cache pipeline/critics/expert_cache.py
      - &expert pipeline/tasks/expert.py
      - data/episodes
      - data/critic_data
      - models/planner
      - models/cf
      - models/cq
      - models/dgap
    params:
      - planner.backend
      - planner.num_candidates
      - critics.scoring
      - evaluation
    outs:
      - data/records/tuning
      - reports/plots/sr_vs_tau.csv:
          cache: false
    metrics:
      - reports/tuning.json:
          cache: false

  evaluate:
    cmd: python stages/run_evaluation.py
    deps:
      - stages/run_evaluation.py
      - *config
      - *io
      - *orchestration
      - *provenance
      - *paths
      - *env
      - *episode
      - *replay
      - *text
      - *stop
      - &methods pipeline/methods.py
      - pipeline/tasks/generator.py
      - *planners
      - *reproducibility
      - pipeline/agents
      - *evaluation
      - *records
      - *critic_base
      - *metric_modules
      - *critic_encoding
      - *critic_network
      - *layer_cache
      - *scorer
      - *quantization
      - *oracle
      - *expert_cache
      - *expert
      - data/episodes
      - data/test_episodes
      - models/planner
      - models/cf
      - models/cq
      - models/dgap
      - models/program_writer
      - reports/tuning.json
    params:
      - planner.backend
      - planner.num_candidates
      - critics.scoring
      - evaluation
    outs:  # main methods and ablations on one pool (shared caches), their records apart
      - data/records/main:
          persist: true  # a killed run resumes from the records already written
      - data/records/ablations:
          persist: true

  report:
    cmd: python stages/report.py
    deps:
      - stages/report.py
      - *config
      - *io
      - *orchestration
      - *provenance
      - *paths
      - *records
      - pipeline/reports
      - data/records/main
      - data/records/ablations
      - reports/tuning.json
      - reports/plots/sr_vs_tau.csv
      - models/planner/planner_meta.json
      - data/episodes
      - data/test_episodes
      - pipeline/tasks
      - *methods
      - pipeline/env
      - *text
      - *stop
      - *oracle  # the expert_agreement's steps_to_goal
      - *expert_cache
    params:
      - planner.backend.type
      - planner.backend.model
      - critics.feasibility.backbone
      - evaluation.max_steps
      - evaluation.steps_per_expert_step
      - evaluation.workers
    outs:
      - reports/table2.md:
          cache: false
      - reports/table3.md:
          cache: false
      - reports/table2.csv:
          cache: false
      - reports/table3.csv:
          cache: false
      - reports/eval_summary.csv:
          cache: false
      - reports/failures_by_error_type.csv:
          cache: false
      - reports/failures_by_error_type.md:
          cache: false
      - reports/plots/sr_by_method.png:
          cache: false
      - reports/plots/sr_vs_tau.png:
          cache: false
    metrics:
      - reports/eval_metrics.json:
          cache: false
      - reports/planner_metrics.json:
          cache: false
    plots:
      - reports/plots/sr_by_method.csv:
          cache: false
          x: method
          y: sr
          template: bar_horizontal

# Training curves of the critics (dvclive's file layout, see train_critic), x = the Trainer's step:
# `dvc plots show` / `dvc plots diff` draw the train and validation loss and the validation metrics per critic.
plots:
  - cf_loss:
      title: C_F loss (train, validation)
      x: step
      y_label: loss
      y:
        reports/training/cf/plots/metrics/train/loss.tsv: loss
        reports/training/cf/plots/metrics/eval/loss.tsv: loss
  - cf_validation:
      title: C_F validation metrics
      x: step
      y_label: value
      y:
        reports/training/cf/plots/metrics/eval/accuracy.tsv: accuracy
        reports/training/cf/plots/metrics/eval/f1.tsv: f1
        reports/training/cf/plots/metrics/eval/roc_auc.tsv: roc_auc
  - cq_loss:
      title: C_Q loss (train, validation)
      x: step
      y_label: loss
      y:
        reports/training/cq/plots/metrics/train/loss.tsv: loss
        reports/training/cq/plots/metrics/eval/loss.tsv: loss
  - cq_validation:
      title: C_Q validation metrics
      x: step
      y_label: value
      y:
        reports/training/cq/plots/metrics/eval/mse.tsv: mse
        reports/training/cq/plots/metrics/eval/spearman.tsv: spearman
  - dgap_loss:
      title: DGAP loss (train, validation)
      x: step
      y_label: loss
      y:
        reports/training/dgap/plots/metrics/train/loss.tsv: loss
        reports/training/dgap/plots/metrics/eval/loss.tsv: loss
  - dgap_validation:
      title: DGAP validation metrics
      x: step
      y_label: value
      y:
        reports/training/dgap/plots/metrics/eval/mse.tsv: mse
        reports/training/dgap/plots/metrics/eval/spearman.tsv: spearman
