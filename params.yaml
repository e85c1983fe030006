# Validated by pipeline/config.py (unknown keys and wrong types are errors).
episodes:
  seed: 0
  apartment_dir: ../shared/virtualhome/scenes
  held_out_apartments:
  - TrimmedTestScene3
  - TrimmedTestScene6
  n_train: 400
  n_validation: 60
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
    max_length: 320  # the longest prompt is ~300 tokens; at 256 the goal was cut off in 14-37% of steps
    epochs: 12.0  # 6 epochs: next-action top-1 0.35 on validation, 12: 0.53 (measured; the policy underfits)
    batch_size: 16
    learning_rate: 0.002
    dropout: 0.0
    seed: 0
    max_train_examples: 6000
  num_candidates: 4
synthesis:
  seed: 0
  negatives_per_state: 3
  suboptimal_per_state: 2
  beam_candidates: 3
  max_train_states: 1200
  max_eval_states: 120
  premature_done_rate: 0.25  # states that also get a (suboptimal) row for the planner's stop signal
critics:
  preset: cpu
  table1_backbone: roberta-base
  feasibility:
    backbone: minilm
    num_layers: 3
    max_length: 256
    learning_rate: 0.0003
    weight_decay: 0.01
    warmup_ratio: 0.1
    batch_size: 16
    epochs: 2.0
    seed: 42
    max_train_rows: 3600  # C_F: more rows (its accuracy gates DDCG online); 5000 took 1087 s, over the 15-minute budget
    max_val_rows: 600
    evals_per_epoch: 1
    class_balance: verb  # feasible rows of open/close/switch... weighted up to their verb's infeasible ones
  quality:
    backbone: minilm
    num_layers: 3
    max_length: 256
    learning_rate: 0.0003
    weight_decay: 0.01
    warmup_ratio: 0.1
    batch_size: 16
    epochs: 2.0
    seed: 42
    max_train_rows: 3200  # 2500 (549 s) left C_Q unable to tell the expert from the planner's beam (mean 6.7 vs 6.7)
    max_val_rows: 600
    evals_per_epoch: 1
  dgap:
    backbone: minilm
    num_layers: 3
    max_length: 256
    learning_rate: 0.0003
    weight_decay: 0.01
    warmup_ratio: 0.1
    batch_size: 16
    epochs: 2.0
    seed: 42
    max_train_rows: 2500
    max_val_rows: 600
    evals_per_epoch: 1
  scoring:
    batch_size: 64
    quantize: true
    cache_size: 100000
    num_threads:
evaluation:
  seed: 0
  max_steps: 25
  steps_per_expert_step: 1.5  # a longer episode gets 1.5x its expert plan: 7 of the 30 Novel Tasks plans exceed 25 steps
  max_retries: 3
  fallback: best_rejected
  sim_feedback: true  # DDCG and DGAP read the simulator's failure of their last action (pipeline/agents/ddcg.py)
  judge_stop: true  # their critics judge the planner's stop signal like an action
  stop_tau:  # the score the stop needs besides tau (empty: tau alone); the tune stage picks one of the grid
  stop_tau_grid:  # searched last, above the tuned tau (DGAP's stop bar too)
  - 7.0
  - 9.0
  selection: argmax
  tau_grid:
  - 4.0
  - 6.0
  - 8.0
  beta_grid:  # C_Q's 3-10 band spans 7 nats of Eq. 3 at beta 1, 1.75 at 4: 2 fills the gap
  - 1.0
  - 2.0
  - 4.0
  dgap_threshold_grid:  # DGAP's own: at 4 it was best and at 6 it reached 0 on validation, so lower ones are searched too
  - 2.0
  - 3.0
  - 4.0
  - 6.0
  feasibility_threshold: 0.6  # C_F's while tau and beta are tuned; then the tune stage picks one of:
  feasibility_threshold_grid:
  - 0.5
  - 0.6
  - 0.7
  planner_timeout_s: 120.0
  tree_planner_plans: 2
  episodes_per_split: 30
  validation_episodes: 16
  task_runner: processes
  workers: 2
  dask_address:
  methods:
  - lid
  - inner_monologue
  - dgap
  - progprompt
  - tree_planner
  - mldt
  - ddcg
  - ddcg_no_cf
  - ddcg_no_cq
  - ddcg_no_sim
