# @package scene.effects
# Turn surface tension on (absent = off): `lfcc data +effects=surface_tension`, then change its method or
# coefficient as usual, e.g. scene.effects.surface_tension.coefficient=...; several: +effects=[surface_tension,drag].
surface_tension:
  method: akinci_2013
  coefficient: 0.05
