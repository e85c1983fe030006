"""Tables 2 and 3, plots and DVC metrics, regenerated from the per-episode records."""
