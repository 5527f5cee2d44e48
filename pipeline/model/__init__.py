"""The paper's network, the PCNN baseline, integration (eqs 10-14) and the loss (eqs 16-17)."""
