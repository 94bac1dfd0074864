"""Sweeps: cells of config overrides -> data -> train -> fine-tune -> evaluate."""
