"""The methods of Tables 2 and 3 in row order: the one list that evaluation runs and the report prints."""

TABLE2_METHODS = ("mldt", "lid", "lid_checked", "progprompt", "tree_planner", "inner_monologue", "dgap", "ddcg")
# each removes or replaces one component of DDCG; ddcg_no_sim and the oracle rows are ours
ABLATIONS = (
    "ddcg_no_cf",
    "ddcg_no_cq",
    "ddcg_no_sim",
    "ddcg_oracle",
    "ddcg_oracle_cf",
    "ddcg_oracle_cq",
)
TABLE3_METHODS = ("ddcg", *ABLATIONS)
