"""Online evaluation: every method on every split, fanned out by a Prefect task runner, resumable."""
