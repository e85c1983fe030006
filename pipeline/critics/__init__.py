"""The Feasibility Critic C_F, the Quality Critic C_Q and DGAP's single confounded critic."""
