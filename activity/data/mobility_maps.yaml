# Topological maps of the mobility simulators (activity.datasets), coordinates in metres,
# x east, y north. See docs/mobility.md.
schema_version: 1
maps:
  home-junctions:
    description: The thesis's Figure 3.1 setting (12 junctions, 6 locations of interest); coordinates are ours
    junctions:
      1: [-4, 3]
      2: [8, 3]
      3: [-7, -8]
      4: [11, -4]
      5: [5, -11]
      6: [-8, -4]
      7: [0, 0]
      8: [5, 0]
      9: [0, -4]
      10: [-4, -6]
      11: [8, -2]
      12: [3, -8]
    edges: [[1, 7], [7, 8], [2, 8], [7, 9], [9, 10], [3, 10], [8, 11], [4, 11], [9, 12], [5, 12], [6, 10]]
    locations:
      BED: {centre: [-6, 5], junction: 1}
      KIT: {centre: [10, 5], junction: 2}
      BAT: {centre: [-9, -9], junction: 3}
      LRO: {centre: [13, -5], junction: 4}
      LAU: {centre: [6, -13], junction: 5}
      MED: {centre: [-10, -3], junction: 6}
    # 19 location cells: the Voronoi cells of these centres (6 rooms, 13 corridor parts)
    cells:
      - {name: 'room BED', centre: [-6, 5]}
      - {name: 'room KIT', centre: [10, 5]}
      - {name: 'room BAT', centre: [-9, -9]}
      - {name: 'room LRO', centre: [13, -5]}
      - {name: 'room LAU', centre: [6, -13]}
      - {name: 'room MED', centre: [-10, -3]}
      - {name: 'edge 1-7 a', centre: [-3, 2.25]}
      - {name: 'edge 1-7 b', centre: [-1, 0.75]}
      - {name: 'edge 7-8 a', centre: [1.25, 0]}
      - {name: 'edge 7-8 b', centre: [3.75, 0]}
      - {name: 'edge 2-8', centre: [6.5, 1.5]}
      - {name: 'edge 7-9', centre: [0, -2]}
      - {name: 'edge 9-10', centre: [-2, -5]}
      - {name: 'edge 3-10', centre: [-5.5, -7]}
      - {name: 'edge 8-11', centre: [6.5, -1]}
      - {name: 'edge 4-11', centre: [9.5, -3]}
      - {name: 'edge 9-12', centre: [1.5, -6]}
      - {name: 'edge 5-12', centre: [4, -9.5]}
      - {name: 'edge 6-10', centre: [-6, -5]}
    # Table 3.1's paths (junctions visited)
    routes:
      - {from: BED, to: KIT, adl: tokit, junctions: [1, 7, 8, 2]}
      - {from: KIT, to: BAT, adl: tobat, junctions: [2, 8, 7, 9, 10, 3]}
      - {from: BAT, to: BED, adl: tobed, junctions: [3, 10, 9, 7, 1]}
      - {from: BED, to: LRO, adl: toliv, junctions: [1, 7, 8, 11, 4]}
      - {from: LRO, to: KIT, adl: tokit, junctions: [4, 11, 8, 2]}
      - {from: KIT, to: LAU, adl: tolau, junctions: [8, 7, 9, 12, 5]}
      - {from: LAU, to: LRO, adl: toliv, junctions: [5, 12, 9, 7, 8, 11, 4]}
  home-motion:
    description: The thesis's Figure 4.6 setting (5 locations of interest); axis-aligned corridors, coordinates are ours
    locations:
      BED: {centre: [0, 10]}
      KIT: {centre: [-6, 6]}
      BAT: {centre: [6, 10]}
      MED: {centre: [11, 6]}
      LAU: {centre: [16, 13]}
    # a route: the corner points from the start location's centre to the destination's
    routes:
      - {from: BED, to: KIT, adl: KIT, points: [[0, 10], [0, 6], [-6, 6]]}
      - {from: KIT, to: BAT, adl: BAT, points: [[-6, 6], [6, 6], [6, 10]]}
      - {from: BAT, to: BED, adl: BED, points: [[6, 10], [6, 6], [0, 6], [0, 10]]}
      - {from: BED, to: LAU, adl: LAU, points: [[0, 10], [0, 6], [12, 6], [12, 9], [16, 9], [16, 13]]}
      - {from: BED, to: MED, adl: MED, points: [[0, 10], [0, 6], [11, 6]]}
      - {from: MED, to: LAU, adl: LAU, points: [[11, 6], [12, 6], [12, 9], [16, 9], [16, 13]]}
      - {from: BAT, to: MED, adl: MED, points: [[6, 10], [6, 6], [11, 6]]}
    # 19 location cells: the Voronoi cells of these centres (5 rooms, 14 corridor points)
    cells:
      - {name: 'room BED', centre: [0, 10.5]}
      - {name: 'room KIT', centre: [-6.5, 6]}
      - {name: 'room BAT', centre: [6, 10.5]}
      - {name: 'room MED', centre: [10.8, 5.5]}
      - {name: 'room LAU', centre: [16, 13.5]}
      - {name: 'corridor 1', centre: [0, 8]}
      - {name: 'corridor 2', centre: [0, 6]}
      - {name: 'corridor 3', centre: [-2, 6]}
      - {name: 'corridor 4', centre: [-4, 6]}
      - {name: 'corridor 5', centre: [2, 6]}
      - {name: 'corridor 6', centre: [4, 6]}
      - {name: 'corridor 7', centre: [6, 6]}
      - {name: 'corridor 8', centre: [6, 8]}
      - {name: 'corridor 9', centre: [8.5, 6]}
      - {name: 'corridor 10', centre: [12.3, 6.5]}
      - {name: 'corridor 11', centre: [12, 8.5]}
      - {name: 'corridor 12', centre: [14, 9]}
      - {name: 'corridor 13', centre: [16, 9]}
      - {name: 'corridor 14', centre: [16, 11]}
