# The power-walker ADLs on a topological map (the thesis's Chapter 3, Table 3.1).
# 16 APs (walk towards one of the 11 junctions Table 3.1's paths visit; five support
# activities), 10 ADLs. Junction 6 (the medical-room door) is on the map but on no path.
# A navigational ADL is the destination; its APs are the junctions visited on the way
# (Table 3.1's paths). Two paths lead to the kitchen (from the bedroom, from the living room)
# and two to the living room (from the bedroom, from the laundry): each alternative prefix is an
# optional `seq`, so the first-order structure accepts both paths (and a few mixtures of them,
# e.g. J01 J07 J04 J11 J08 J02 for tokit, that the simulator never produces).
# Junctions 1-6 are the doors of the six locations of interest (1 bedroom, 2 kitchen,
# 3 bathroom, 4 living room, 5 laundry, 6 medical room); 7-12 are corridor junctions.
# See docs/mobility.md.
schema_version: 1
name: mobility-walker-map
description: Walker ADLs of the thesis's Table 3.1 (navigation on a 12-junction topological map)

aps:
  J01: Walk towards junction 1 (bedroom door)
  J02: Walk towards junction 2 (kitchen door)
  J03: Walk towards junction 3 (bathroom door)
  J04: Walk towards junction 4 (living-room door)
  J05: Walk towards junction 5 (laundry door)
  J07: Walk towards junction 7
  J08: Walk towards junction 8
  J09: Walk towards junction 9
  J10: Walk towards junction 10
  J11: Walk towards junction 11
  J12: Walk towards junction 12
  RW: Recall the walker from its park location
  WGA: Send the walker away to its park location
  SU: Stand up with the support of the walker
  SD: Sit down with the support of the walker
  GAN: General assistive navigation, locally in a room

adls:
  tobed:
    description: Going to the bedroom (from the bathroom, 3-10-9-7-1)
    steps: [J03, J10, J09, J07, J01]
  tokit:
    description: Going to the kitchen (from the bedroom 1-7-8-2, from the living room 4-11-8-2)
    steps: [{seq: [J01, J07], optional: true}, {seq: [J04, J11], optional: true}, J08, J02]
  tobat:
    description: Going to the bathroom (from the kitchen, 2-8-7-9-10-3)
    steps: [J02, J08, J07, J09, J10, J03]
  toliv:
    description: Going to the living room (from the bedroom 1-7-8-11-4, from the laundry 5-12-9-7-8-11-4)
    steps: [{seq: [J05, J12, J09], optional: true}, {ap: J01, optional: true}, J07, J08, J11, J04]
  tolau:
    description: Going to the laundry (from the kitchen, 8-7-9-12-5)
    steps: [J08, J07, J09, J12, J05]
  RW:
    description: Recall the walker
    steps: [RW]
  WGA:
    description: Walker go away
    steps: [WGA]
  SU:
    description: Stand up
    steps: [SU]
  SD:
    description: Sit down
    steps: [SD]
  GAN:
    description: General assistive navigation (locally in a room)
    steps: [GAN]

# A trip: RW, SU, (GAN), a navigational ADL, (GAN), SD, WGA; the next trip starts where this
# one ended. Days start with RW and end with WGA.
top:
  transitions:
    RW: [SU]
    SU: [GAN, tobed, tokit, tobat, toliv, tolau]
    GAN: [tobed, tokit, tobat, toliv, tolau, SD]
    tobed: [GAN, SD]
    tokit: [GAN, SD]
    tobat: [GAN, SD]
    toliv: [GAN, SD]
    tolau: [GAN, SD]
    SD: [WGA]
    WGA: [RW]
  start: [RW]
  end: [WGA]
