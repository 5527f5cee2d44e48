"""Side-by-side timings (lfcc bench): medians over repeats, ratios in one run."""
