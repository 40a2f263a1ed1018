# The grasping-and-manipulation grammar of hoi (after the thesis's Tables 5.2 and 5.3).
# 19 action primitives (APs), 11 activities (ADLs), 6 object classes.
# Edit this file (or pass your own) to add an activity: no code changes needed.
# See docs/grammar.md for the step syntax.
schema_version: 1
name: thesis-grasping

objects: [mug, cup, bottle, hammer, spray_bottle, salt_sprinkler]

aps:
  APPRH: Approach to grasp an object
  APTWH: Approach to grasp with a twisted (inverted) hand
  RETRT: Retreat the hand to its rest position
  PUTBK: Put the grasped object back on the table
  GRTOP: Grasp the object from the top
  GRHDL: Grasp the object by its handle
  GRMID: Grasp the object around its middle
  GRTUE: Grasp the object at its tool-use end
  LIFT: Lift the grasped object
  TILT: Tilt the grasped object
  UNTLT: Un-tilt the grasped object
  LWRTL: Lower the object (tool)
  RAITL: Raise the object (tool)
  MVTOU: Move the object towards you
  RELSE: Release the grasped object
  GRBOT: Grasp the object from the bottom
  INVRT: Invert the grasped object by 180 degrees
  PERLTGR: Press and release the trigger of a spray bottle
  SHAKE: Shake a salt sprinkler

# Role of each ADL in a session: a session is  approach -> activity -> retreat -> approach -> ...
adls:
  APPRH:
    description: Approach to grasp objects in a given space
    role: approach
    steps: [APPRH]
  APTWH:
    description: Approach to grasp objects with an inverted hand
    role: approach
    steps: [APTWH]
  RETRT:
    description: Retreat the hand into its original position
    role: retreat
    steps: [RETRT]
  POUR:
    description: Pour from a mug or a bottle
    objects: [mug, cup, bottle]
    approaches: [APPRH, APTWH]
    steps: [{any: [GRMID, GRHDL]}, LIFT, TILT, UNTLT, PUTBK, RELSE]
  HNDOVR:
    description: Hand an object over to another person
    objects: [mug, cup, bottle, hammer, spray_bottle, salt_sprinkler]
    steps: [{any: [GRTOP, GRMID, GRHDL]}, LIFT, MVTOU, RELSE]
  TLUSE:
    description: Use a tool (hammer a nail)
    objects: [hammer]
    steps: [GRTUE, LIFT, {seq: [RAITL, LWRTL], repeat: [2, 5]}, PUTBK, RELSE]
  SPRAY:
    description: Spray from a spray bottle
    objects: [spray_bottle]
    steps: [{any: [GRHDL, GRMID]}, LIFT, {seq: [PERLTGR], repeat: [1, 4]}, PUTBK, RELSE]
  DSHWSH:
    description: Load an object such as a mug into a dishwasher (inverted)
    objects: [mug, cup]
    approaches: [APPRH, APTWH]
    steps: [{any: [GRTOP, GRHDL]}, LIFT, INVRT, PUTBK, RELSE]
  DRINK:
    description: Drink from a mug or a bottle
    objects: [mug, cup, bottle]
    steps: [{any: [GRMID, GRHDL]}, LIFT, MVTOU, TILT, UNTLT, PUTBK, RELSE]
  SHIFT:
    description: Shift an object from one location to another
    objects: [mug, cup, bottle, spray_bottle, salt_sprinkler]
    steps: [{any: [GRTOP, GRMID, GRBOT]}, LIFT, PUTBK, RELSE]
  SPRINKLE:
    description: Sprinkle salt with a salt sprinkler
    objects: [salt_sprinkler]
    steps: [{any: [GRMID, GRBOT]}, LIFT, TILT, {seq: [SHAKE], repeat: [2, 5]}, UNTLT, PUTBK, RELSE]
