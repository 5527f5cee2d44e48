# @package scene.effects
# Turn vorticity on (absent = off): `lfcc data +effects=vorticity`, then change its method or
# coefficient as usual, e.g. scene.effects.vorticity.coefficient=...; several: +effects=[surface_tension,drag].
vorticity:
  method: vorticity_confinement
  coefficient: 0.01
