"""Stage 5: `lfcc eval`, the paper's Table 1/2 protocol, rollouts and timing (reference-notes §6)."""
