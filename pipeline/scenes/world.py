"""What every scene shares, defined once: the solver simulates with it, stores record it, and the
learned step integrates with the store's record of it."""

GRAVITY = (0.0, -9.81, 0.0)  # m/s^2
