# @package scene.effects
# Turn drag on (absent = off): `lfcc data +effects=drag`, then change its method or
# coefficient as usual, e.g. scene.effects.drag.coefficient=...; several: +effects=[surface_tension,drag].
drag:
  method: macklin_2014
  coefficient: 0.01
