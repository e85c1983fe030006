"""Episodes (apartment + initial configuration + goal), the expert planner and the splits."""
