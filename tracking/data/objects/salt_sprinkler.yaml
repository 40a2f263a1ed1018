# Procedural salt sprinkler (no YCB model): a glass body with a metal cap, revolved profile.
schema_version: 1
name: salt_sprinkler
class: salt_sprinkler
procedural:
  kind: revolve
  sections: 40
  profile_m: [[0.0, 0.0], [0.024, 0.0], [0.025, 0.004], [0.025, 0.072], [0.0255, 0.074],
              [0.0255, 0.094], [0.021, 0.100], [0.0, 0.101]]   # (radius, height) pairs
scale: 1.0
up_axis: "+z"
front_axis: "+x"
axis_xy: [0.0, 0.0]
symmetry: axial       # revolved profile
grasps:
  GRMID: {kind: side, z_frac: 0.0, azimuth_deg: 180, standoff_m: 0.026, preshape: power_small}
  GRBOT: {kind: side, z_frac: -0.6, azimuth_deg: 180, standoff_m: 0.026, preshape: power_small}
  GRTOP: {kind: top, finger_azimuth_deg: 90, standoff_m: 0.028, preshape: top}
