"""Training: the loop (loop.py), checkpoints written and read (checkpoint.py), `lfcc train` (stage.py)."""
