# Every value lives here; pipeline/config.py checks types (a missing or unknown key is an error that names it).
episodes:
  seed: 0  # train and validation
  test_seed: 20261216  # the three test splits (a fresh draw: docs/draws.md)
  apartment_dir: ../shared/virtualhome/scenes
  held_out_apartments:
  - TrimmedTestScene3
  - TrimmedTestScene6
  n_train: 400
  n_validation: 120
  n_in_distribution: 100
  n_novel_scenes: 100
  n_novel_tasks: 100
  min_predicates: 1
  max_predicates: 3
  max_count: 2
  distractors: 3
  held_out_destination_fraction: 0.25
  held_out_pair_fraction: 0.2
  max_generation_attempts: 200
  novel_scenes_apartment_fraction: 0.5
  novel_tasks_longer_fraction: 0.5
  shortest_plan_episodes: 30
  shortest_plan_budget: 2000
planner:
  backend:
    type: local
    base_url: https://api.openai.com/v1
    model: gpt-4
    api_key_env: OPENAI_API_KEY
    timeout_s: 30.0
    max_retries: 4
    prompt: replanning
    model_path:
    temperature: 0.0
    max_new_tokens: 48
    cache_path: data/llm_cache.jsonl
    replay_only: false
    plan_max_new_tokens: 512
    few_shot: true
    seed: 0
    backoff_base_s: 1.0
    backoff_max_s: 30.0
    request_logprobs: true
    device: auto
  local:
    n_layer: 3
    n_head: 4
    n_embd: 96
    max_length: 512  # above the longest training prompt (docs/deviations.md), so the goal is not cut
    epochs: 12.0
    batch_size: 16
    batches_by_length: false
    learning_rate: 0.002
    dropout: 0.0
    seed: 0
    max_train_examples: 6000
    history_shown:  # empty: the whole history
    visited_rooms: true
    dagger:
      rounds: 0
      episodes_per_round: 200
      epochs: 2.0
      validation_episodes: 40
      rollout_beams: 1
  program_writer:  # ProgPrompt's and Tree-Planner's whole programs under the local backend
    warm_start: true  # on from models/planner (its size kept, so n_layer, n_head, n_embd apply from scratch only)
    n_layer: 3
    n_head: 4
    n_embd: 96
    max_length: 512
    max_new_tokens: 160
    frequency_penalty: 0.15
    epochs: 6.0
    batch_size: 16
    batches_by_length: false
    learning_rate: 0.002
    dropout: 0.0
    seed: 0
  num_candidates: 4
synthesis:
  seed: 0
  negatives_per_state: 3
  suboptimal_per_state: 2
  beam_candidates: 3
  max_train_states: 2400
  max_eval_states: 300
  visited_episodes: 0  # ours: rows at the states the planner visits as LID on this many train episodes
  visited_max_steps: 25
critics:
  preset: cpu
  table1_backbone: roberta-base
  feasibility:
    backbone: minilm
    num_layers: 3
    frozen_layers: 2  # the embeddings and layers 1-2 keep their pretrained weights and run once per pack
    max_length: 256
    learning_rate: 0.0003
    weight_decay: 0.01
    warmup_ratio: 0.1
    batch_size: 16
    epochs: 2.0
    seed: 42
    max_train_rows:  # every synthesized train row
    max_val_rows: 600
    evals_per_epoch: 1
    class_balance: verb  # feasible rows of open/close/switch... weighted up to their verb's infeasible ones
  quality:
    backbone: minilm
    num_layers: 3
    frozen_layers: 1  # C_Q ranks better with two layers learning (docs/deviations.md, "Frozen lower layers")
    max_length: 256
    learning_rate: 0.0003
    weight_decay: 0.01
    warmup_ratio: 0.1
    batch_size: 16
    epochs: 2.0
    seed: 42
    max_train_rows:  # every feasible train row
    max_val_rows: 600
    evals_per_epoch: 1
    class_balance: none
  dgap:
    backbone: minilm
    num_layers: 3
    frozen_layers: 1  # as C_Q: DGAP's one score does its job too
    max_length: 256
    learning_rate: 0.0003
    weight_decay: 0.01
    warmup_ratio: 0.1
    batch_size: 16
    epochs: 2.0
    seed: 42
    max_train_rows:  # every row: the same data as C_F and C_Q together
    max_val_rows: 600
    evals_per_epoch: 1
    class_balance: none
  scoring:
    batch_size: 64
    quantize: true
    cache_size: 100000
    num_threads:
evaluation:
  seed: 0
  max_steps: 25
  steps_per_expert_step: 1.5  # a longer task gets 1.5x its expert plan, the same for every method
  candidate_budget: 8  # distinct candidates per step, the same for every guided method
  sim_feedback: true  # DDCG and DGAP read the simulator's failure of their last action (pipeline/agents/ddcg.py)
  selection: argmax
  threshold_percentiles:  # tau's and DGAP's grids: these percentiles of each one's scores on validation, and none
  - 10
  - 25
  - 50
  beta_grid:
  - 1.0
  - 2.0
  - 4.0
  feasibility_threshold: 0.6  # C_F's while tau and beta are tuned; then the tune stage picks one of:
  feasibility_threshold_grid:
  - 0.5
  - 0.6
  - 0.7
  planner_timeout_s: 120.0
  tree_planner_plans: 50  # Tree-Planner's plan sampling, as its code (run.py:19-25, 104): N 50, temperature 0.8, top-p 0.95
  tree_planner_temperature: 0.8
  tree_planner_top_p: 0.95
  tree_planner_restore: true  # as its code: backtracking restores the state (utils/exec_utils.py:203, 273-277)
  episodes_per_split:  # empty: every episode of each test split
  validation_episodes: 50  # of the validation split, for the tune stage
  task_runner: processes
  workers: 2
  dask_address:
  methods:
  - lid
  - lid_checked
  - inner_monologue
  - dgap
  - progprompt
  - tree_planner
  - mldt
  - ddcg
  - ddcg_no_cf
  - ddcg_no_cq
  - ddcg_no_sim
  - ddcg_oracle  # ours, an upper bound: the simulator as C_F, progress labels as C_Q
  - ddcg_oracle_cf  # ours: the simulator as C_F, the learned C_Q
  - ddcg_oracle_cq  # ours: the learned C_F, progress labels as C_Q
