# Trigger spray bottle: canonical +x points along the nozzle (the trigger side).
schema_version: 1
name: spray_bottle
class: spray_bottle
mesh: ../ycb/022_windex_bottle.ply
scale: 1.0
up_axis: "+z"
front_axis: "+y"
axis_xy: auto
symmetry: none            # nozzle and trigger
grasps:
  GRHDL: {kind: side, z_frac: 0.45, azimuth_deg: 180, standoff_m: 0.03, preshape: trigger}
  GRMID: {kind: side, z_frac: -0.2, azimuth_deg: 180, standoff_m: 0.028, preshape: power}
  GRBOT: {kind: side, z_frac: -0.7, azimuth_deg: 180, standoff_m: 0.028, preshape: power}
  GRTOP: {kind: top, finger_azimuth_deg: 0, standoff_m: 0.03, preshape: top}
