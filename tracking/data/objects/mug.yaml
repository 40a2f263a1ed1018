# Object description read by tracking.objects.load_object_from_yaml (schema in tracking/objects.py).
schema_version: 1
name: mug
class: mug
mesh: ../ycb/025_mug.ply        # relative to this file; any format trimesh reads
scale: 1.0                      # mesh units -> metres
up_axis: "+z"                   # mesh axis pointing up when the object stands on the table
front_axis: "+x"                # mesh axis that becomes canonical +x (the handle side)
axis_xy: auto                   # body axis: centre of the lowest 10 % of the mesh
symmetry: none                  # the handle
grasps:
  GRMID: {kind: side, z_frac: 0.0, azimuth_deg: 180, standoff_m: 0.028, preshape: power}
  GRBOT: {kind: side, z_frac: -0.6, azimuth_deg: 180, standoff_m: 0.028, preshape: power}
  GRHDL: {kind: side, z_frac: 0.1, azimuth_deg: 0, standoff_m: 0.022, preshape: hook}
  GRTOP: {kind: top, height_ref: bbox_top, finger_azimuth_deg: 90, standoff_m: 0.03, preshape: top}
