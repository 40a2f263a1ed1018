# The hammer rests lying flat: canonical z is the table normal of that resting pose, x runs along
# the handle towards the head (principal horizontal axis, head end = the end with the larger
# cross-section), y across. All its grasps come from above.
schema_version: 1
name: hammer
class: hammer
mesh: ../ycb/048_hammer.ply
scale: 1.0
up_axis: "+z"
front_axis: principal
axis_xy: [0.0, 0.0]
symmetry: none
grasps:
  GRTUE: {kind: top, xy_m: [-0.11, 0.0], finger_azimuth_deg: 90, standoff_m: 0.026, preshape: tool}
  GRHDL: {kind: top, xy_m: [-0.05, 0.0], finger_azimuth_deg: 90, standoff_m: 0.026, preshape: tool}
  GRMID: {kind: top, xy_m: [0.02, 0.0], finger_azimuth_deg: 90, standoff_m: 0.026, preshape: tool}
  GRTOP: {kind: top, xy_m: [0.13, 0.0], finger_azimuth_deg: 0, standoff_m: 0.03, preshape: top}
