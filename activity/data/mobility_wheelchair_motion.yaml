# The wheelchair ADLs from human motion primitives (the thesis's Chapter 4, Tables 4.1-4.3).
# 9 APs (Table 4.1 without the walker-only SU and SD, plus GAN), 8 ADLs (Table 4.4's columns; Table 4.2's
# "to living room" has no path in Table 4.3 and is left out).
# Two corrections of Table 4.3, both forced by its own headings: "Going to Bedroom" reads
# GSS-TR-GSW-TL-GSN, but a left turn while heading west faces south, so the fourth AP is TR;
# "Medical -> Laundry" starts with "GS", which is GSE (the medical room is entered heading east
# and the laundry path of the bedroom goes on east from there). See docs/mobility.md.
schema_version: 1
name: mobility-wheelchair-motion
description: Wheelchair ADLs of the thesis's Table 4.3 from motion primitives

aps:
  RW: Recall the wheelchair
  WGA: Wheelchair go away
  GSN: Go straight northwards
  GSW: Go straight westwards
  GSE: Go straight eastwards
  GSS: Go straight southwards
  TL: Turn left
  TR: Turn right
  GAN: General assistive navigation, locally in a room

adls:
  RW:
    description: Recall the wheelchair
    steps: [RW]
  WGA:
    description: Wheelchair go away
    steps: [WGA]
  BED:
    description: To the bedroom (from the bathroom GSS-TR-GSW-TR-GSN)
    steps: [GSS, TR, GSW, TR, GSN]
  KIT:
    description: To the kitchen (from the bedroom GSS-TR-GSW)
    steps: [GSS, TR, GSW]
  BAT:
    description: To the bathroom (from the kitchen GSE-TL-GSN)
    steps: [GSE, TL, GSN]
  LAU:
    description: To the laundry (from the bedroom GSS-TL-GSE-TL-GSN-TR-GSE-TL-GSN, from the medical room GSE-TL-GSN-TR-GSE-TL-GSN)
    steps: [{ap: GSS, optional: true}, {ap: TL, optional: true}, GSE, TL, GSN, TR, GSE, TL, GSN]
  MED:
    description: To the medical room (from the bedroom or the bathroom GSS-TL-GSE)
    steps: [GSS, TL, GSE]
  GAN:
    description: General assistive navigation (locally in a room)
    steps: [GAN]

top:
  transitions:
    RW: [GAN, BED, KIT, BAT, LAU, MED]
    GAN: [BED, KIT, BAT, LAU, MED, WGA]
    BED: [GAN, WGA]
    KIT: [GAN, WGA]
    BAT: [GAN, WGA]
    LAU: [GAN, WGA]
    MED: [GAN, WGA]
    WGA: [RW]
  start: [RW]
  end: [WGA]
