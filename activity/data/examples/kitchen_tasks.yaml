# An example two-level grammar without the thesis's roles: kitchen tasks (top level) made of
# hand actions (sub-states) that several tasks share. See docs/grammar.md for the format.
#   activity.Grammar.load("activity/data/examples/kitchen_tasks.yaml")
#   hoi synth corpus --features-only --grammar activity/data/examples/kitchen_tasks.yaml ...
schema_version: 1
name: kitchen-tasks

aps:
  reach: Reach for an object
  take: Take the object
  put: Put the object down
  open: Open a container or a lid
  close: Close a container or a lid
  pour: Pour from the held object
  stir: Stir with the held utensil
  cut: Cut with the held knife
  wipe: Wipe a surface
  idle: Hands at rest

adls:
  make_coffee:
    description: Make a cup of coffee
    steps:
      - reach
      - take
      - {any_order: [open, pour, close], repeat: [2, 5]}   # any order, any number of times
      - {any: [stir, idle], optional: true}              # one of these (or neither), then move on
      - put
  make_salad:
    description: Cut vegetables and mix a salad
    steps:
      - reach
      - take
      - {seq: [cut, put], repeat: [1, 3]}
      - {ap: stir, optional: true}
  clean_table:
    description: Wipe the table
    steps: [reach, take, {ap: wipe, repeat: [1, 2]}, put]
  rest:
    description: Nothing happens
    steps: [idle]

# Fully connected top level: any task may follow any task (itself included), start and end a
# sequence. To constrain it, list the transitions (and optionally start and end states):
#   top: {transitions: {rest: [make_coffee, make_salad], make_coffee: [rest], ...},
#         start: [rest], end: [rest]}
top: full
