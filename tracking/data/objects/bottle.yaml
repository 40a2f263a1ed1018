schema_version: 1
name: bottle
class: bottle
mesh: ../ycb/006_mustard_bottle.ply
scale: 1.0
up_axis: "+z"
front_axis: "+x"                # the wide side of the bottle faces +-y
axis_xy: auto
symmetry: none                  # the nozzle and the flat sides break it: a half turn about z is a different pose
grasps:
  GRMID: {kind: side, z_frac: -0.1, azimuth_deg: 270, standoff_m: 0.028, preshape: power}
  GRBOT: {kind: side, z_frac: -0.7, azimuth_deg: 270, standoff_m: 0.028, preshape: power}
  GRTOP: {kind: top, finger_azimuth_deg: 0, standoff_m: 0.03, preshape: top}
