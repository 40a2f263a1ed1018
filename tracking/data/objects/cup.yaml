schema_version: 1
name: cup
class: cup
mesh: ../ycb/065-a_cups.ply
scale: 1.0
up_axis: "+z"
front_axis: "+x"                # rotationally symmetric: any horizontal axis
axis_xy: auto
symmetry: axial                 # a round cup: any turn about z maps it onto itself
grasps:
  GRMID: {kind: side, z_frac: 0.0, azimuth_deg: 180, standoff_m: 0.026, preshape: power_small}
  GRBOT: {kind: side, z_frac: -0.6, azimuth_deg: 180, standoff_m: 0.026, preshape: power_small}
  GRTOP: {kind: top, height_ref: bbox_top, finger_azimuth_deg: 90, standoff_m: 0.028, preshape: top}
