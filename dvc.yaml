# The DAG behind Tables 2 and 3. Each stage runs a Prefect flow through a thin script in stages/.
stages:
  build_episodes:
    cmd: python stages/build_episodes.py
    deps:
      - stages/build_episodes.py
      - pipeline/tasks/generator.py
      - pipeline/tasks/expert.py
      - pipeline/tasks/splits.py
      - pipeline/tasks/flow.py
      - pipeline/tasks/episode.py
      - pipeline/env
    params:
      - episodes
    outs:
      - data/episodes
    metrics:
      - reports/episodes_metrics.json:
          cache: false

  train_planner:
    cmd: python stages/train_planner.py
    deps:
      - stages/train_planner.py
      - pipeline/planners/local.py
      - pipeline/planners/flow.py
      - pipeline/text.py
      - data/episodes
    params:
      - planner.local
    outs:
      - models/planner
    metrics:
      - reports/planner_train.json:
          cache: false

  synthesize:
    cmd: python stages/synthesize.py
    deps:
      - stages/synthesize.py
      - pipeline/critics/synthesis.py
      - pipeline/critics/flow.py
      - pipeline/planners/local.py
      - pipeline/text.py
      - data/episodes
      - models/planner
    params:
      - synthesis
    outs:
      - data/critic_data
    metrics:
      - reports/synthesis_stats.json:
          cache: false

  train_cf:
    cmd: python stages/train_critic.py feasibility
    deps: &critic_deps
      - stages/train_critic.py
      - pipeline/critics/model.py
      - pipeline/critics/flow.py
      - data/critic_data
    params:
      - critics.feasibility
      - critics.preset
      - critics.table1_backbone
    outs:
      - models/cf
    metrics:
      - reports/critic_cf_train.json:
          cache: false

  train_cq:
    cmd: python stages/train_critic.py quality
    deps: *critic_deps
    params:
      - critics.quality
      - critics.preset
      - critics.table1_backbone
    outs:
      - models/cq
    metrics:
      - reports/critic_cq_train.json:
          cache: false

  train_dgap:
    cmd: python stages/train_critic.py dgap
    deps: *critic_deps
    params:
      - critics.dgap
      - critics.preset
      - critics.table1_backbone
    outs:
      - models/dgap
    metrics:
      - reports/critic_dgap_train.json:
          cache: false

  evaluate_critics:
    cmd: python stages/evaluate_critics.py
    deps:
      - stages/evaluate_critics.py
      - pipeline/critics/evaluation.py
      - pipeline/critics/scorer.py
      - metrics
      - data/critic_data
      - models/cf
      - models/cq
      - models/dgap
    metrics:
      - reports/critic_metrics.json:
          cache: false

  tune:
    cmd: python stages/tune.py
    deps:
      - stages/tune.py
      - pipeline/evaluation
      - pipeline/agents
      - pipeline/planners
      - pipeline/critics/scorer.py
      - data/episodes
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
    cmd: python stages/run_evaluation.py main
    deps: &eval_deps
      - stages/run_evaluation.py
      - pipeline/evaluation
      - pipeline/agents
      - pipeline/planners
      - pipeline/critics/scorer.py
      - data/episodes
      - models/planner
      - models/cf
      - models/cq
      - models/dgap
      - reports/tuning.json
    params:
      - planner.backend
      - planner.num_candidates
      - critics.scoring
      - evaluation
    outs:
      - data/records/main:
          persist: true  # a killed run resumes from the records already written

  ablations:
    cmd: python stages/run_evaluation.py ablations
    deps: *eval_deps
    params:
      - planner.backend
      - planner.num_candidates
      - critics.scoring
      - evaluation
    outs:
      - data/records/ablations:
          persist: true

  report:
    cmd: python stages/report.py
    deps:
      - stages/report.py
      - pipeline/reports
      - data/records/main
      - data/records/ablations
      - reports/tuning.json
      - reports/plots/sr_vs_tau.csv
    params:
      - planner.backend.type
      - critics.feasibility.backbone
      - evaluation.max_steps
      - evaluation.steps_per_expert_step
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
