"""`lfcc rollout`: the learned simulator on any scene (emitters, exports, render) and the stability suite."""
