"""The paper's published numbers (Tables 2 and 3), printed beside ours for comparison only."""

from pipeline.tasks.generator import TEST_SPLITS as SPLITS  # noqa: F401  (the tables' split order)

SPLIT_NAMES = {"in_distribution": "In-Distribution", "novel_scenes": "Novel Scenes", "novel_tasks": "Novel Tasks"}

# method -> split -> (Exec, SR); None where the paper prints "-"
TABLE2 = {
    "mldt": {"in_distribution": (38.0, 34.0), "novel_scenes": (32.0, 31.0), "novel_tasks": (34.0, 33.0)},
    "lid_checked": {"in_distribution": (None, 46.7), "novel_scenes": (None, 32.2), "novel_tasks": (None, 25.5)},
    "progprompt": {"in_distribution": (87.3, 82.3), "novel_scenes": (38.7, 32.3), "novel_tasks": (49.7, 49.0)},
    "tree_planner": {"in_distribution": (None, None), "novel_scenes": (89.3, 41.7), "novel_tasks": (90.3, 52.3)},
    "inner_monologue": {"in_distribution": (79.7, 79.3), "novel_scenes": (54.3, 53.3), "novel_tasks": (47.3, 46.0)},
    "dgap": {"in_distribution": (93.3, 88.0), "novel_scenes": (71.7, 62.7), "novel_tasks": (73.7, 72.2)},
    "ddcg": {"in_distribution": (95.0, 94.1), "novel_scenes": (73.6, 75.6), "novel_tasks": (83.3, 81.8)},
}
# Each table is copied as printed, though the two disagree on DDCG's Novel Scenes pair (see PAPER_DISCREPANCY).
PAPER_DISCREPANCY = (
    "The paper's Tables 2 and 3 give DDCG-GPT4's Novel Scenes Exec and SR in opposite orders "
    "(73.6 / 75.6 and 75.6 / 73.6); its text says SR 73.6. Each table here copies its own."
)
TABLE3 = {
    "ddcg": {"in_distribution": (95.0, 94.1), "novel_scenes": (75.6, 73.6), "novel_tasks": (83.3, 81.8)},
    "ddcg_no_cf": {"in_distribution": (89.4, 82.3), "novel_scenes": (74.2, 70.1), "novel_tasks": (78.9, 75.0)},
    "ddcg_no_cq": {"in_distribution": (93.1, 90.0), "novel_scenes": (70.5, 63.2), "novel_tasks": (82.5, 80.0)},
}
NAMES = {
    "mldt": "MLDT",
    "lid": "LM policy alone (ours: LID without its action check)",
    "lid_checked": "LID (LM policy, its action check)",
    "progprompt": "ProgPrompt",
    "tree_planner": "Tree-Planner",
    "inner_monologue": "Inner Monologue",
    "dgap": "DGAP",
    "ddcg": "DDCG",
    "ddcg_no_cf": "w/o C_F",
    "ddcg_no_cq": "w/o C_Q",
    "ddcg_no_sim": "w/o simulator feedback (ours, not in the paper)",
    "ddcg_oracle": "DDCG, oracle critics (ours, an upper bound)",
    "ddcg_oracle_cf": "DDCG, oracle C_F + learned C_Q (ours)",
    "ddcg_oracle_cq": "DDCG, learned C_F + oracle C_Q (ours)",
}
PAPER_NAMES = {"lid_checked": "LID-ADG", "dgap": "DGAP-GPT4", "ddcg": "DDCG-GPT4"}
