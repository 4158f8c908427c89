# Abstract scene 1 (the paper's "Abstract 1"): boxes and cylinders in two colours and several
# sizes. Either shape or colour splits the objects into two equal groups, so a participant's
# choice of rule is visible in their arrangement. `big_blue_box` is held out for the
# "object unseen during training" experiment: larger than anything seen in training.
id: abstract_1
version: 1
title: "Abstract 1: boxes and cylinders"
kind: abstract
instructions: >-
  Tidy these objects into two straight lines. Split them either by shape (boxes in one line,
  cylinders in the other) or by colour (red in one line, blue in the other): your choice.
surface: {width: 1.2, depth: 1.0, height: 0.75, colour: "#b9b2a6"}
camera: {position: [0.0, -1.25, 1.15], look_at: [0.0, 0.0, 0.0], fov_degrees: 50}
objects:
  - {id: box_red_s,   name: small red box,    label: Small red box,    mesh: {builder: box}, size: [0.06, 0.06, 0.06], colour: "#d03a2f", shape: box}
  - {id: box_blue_m,  name: blue box,         label: Blue box,         mesh: {builder: box}, size: [0.08, 0.08, 0.08], colour: "#2f5fd0", shape: box}
  - {id: box_red_l,   name: red box,          label: Red box,          mesh: {builder: box}, size: [0.10, 0.10, 0.10], colour: "#d03a2f", shape: box}
  - {id: box_blue_xl, name: large blue box,   label: Large blue box,   mesh: {builder: box}, size: [0.12, 0.12, 0.12], colour: "#2f5fd0", shape: box}
  - {id: cyl_blue_s,  name: small blue cylinder, label: Small blue cylinder, mesh: {builder: cylinder}, size: [0.05, 0.05, 0.07], colour: "#2f5fd0", shape: cylinder}
  - {id: cyl_red_m,   name: red cylinder,     label: Red cylinder,     mesh: {builder: cylinder}, size: [0.07, 0.07, 0.09], colour: "#d03a2f", shape: cylinder}
  - {id: cyl_blue_l,  name: blue cylinder,    label: Blue cylinder,    mesh: {builder: cylinder}, size: [0.09, 0.09, 0.11], colour: "#2f5fd0", shape: cylinder}
  - {id: cyl_red_xl,  name: large red cylinder, label: Large red cylinder, mesh: {builder: cylinder}, size: [0.11, 0.11, 0.13], colour: "#d03a2f", shape: cylinder}
  - {id: big_blue_box, name: biggest blue box, label: Biggest blue box, mesh: {builder: box}, size: [0.15, 0.15, 0.15], colour: "#2f5fd0", shape: box, held_out: true}
