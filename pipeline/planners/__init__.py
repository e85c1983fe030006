"""Base planners behind one interface: `local` (trained here), `openai` (any compatible endpoint), `hf`."""
