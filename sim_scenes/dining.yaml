# The paper's dining table: one place setting for the participant sitting at -y.
# Cutlery lies with its long axis along y (yaw 0 points the handle at the participant).
id: dining
version: 1
title: Dining table
kind: real
instructions: >-
  Lay the table for yourself, sitting on the near side, the way you find it tidy.
surface: {width: 1.2, depth: 0.8, height: 0.75, colour: "#8b5a2b"}
camera: {position: [0.0, -1.1, 0.95], look_at: [0.0, -0.05, 0.0], fov_degrees: 50}
objects:
  - {id: plate,  name: dinner plate,  label: Plate,  mesh: {builder: plate},  size: [0.27, 0.27, 0.025], colour: "#f4f4ef", shape: cylinder}
  - {id: fork,   name: fork,          label: Fork,   mesh: {builder: fork},   size: [0.026, 0.19, 0.015], colour: "#b8bcc4"}
  - {id: knife,  name: knife,         label: Knife,  mesh: {builder: knife},  size: [0.022, 0.22, 0.012], colour: "#b8bcc4"}
  - {id: spoon,  name: spoon,         label: Spoon,  mesh: {builder: spoon},  size: [0.036, 0.18, 0.015], colour: "#b8bcc4"}
  - {id: cup,    name: coffee cup,    label: Cup,    mesh: {builder: cup},    size: [0.115, 0.085, 0.075], colour: "#5a8fc4"}
  - {id: glass,  name: water glass,   label: Glass,  mesh: {builder: glass},  size: [0.075, 0.075, 0.12], colour: "#cfe8f5", shape: cylinder}
  - {id: napkin, name: napkin,        label: Napkin, mesh: {builder: napkin}, size: [0.16, 0.16, 0.012], colour: "#c8423c", shape: box}
  - {id: bowl,   name: soup bowl,     label: Bowl,   mesh: {builder: bowl},   size: [0.16, 0.16, 0.065], colour: "#e9e1cf", shape: cylinder}
  - {id: salt,   name: salt shaker,   label: Salt,   mesh: {builder: shaker}, size: [0.04, 0.04, 0.085], colour: "#f2f2f2", shape: cylinder}
  - {id: pepper, name: pepper shaker, label: Pepper, mesh: {builder: shaker}, size: [0.04, 0.04, 0.085], colour: "#303030", shape: cylinder}
