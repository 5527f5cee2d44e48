"""Stage 2: DFSPH ground truth through SPlisHSPlasH, one worker process per scene."""
