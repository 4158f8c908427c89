# The paper's office desk (a 160 x 80 cm desk). `laptop` is held out for the
# "object unseen during training" experiment. The lamp's arm and the mug's handle point
# along local +x at yaw 0.
id: office
version: 1
title: Office desk
kind: real
instructions: >-
  Set up this desk for yourself, sitting on the near side, the way you find it tidy.
surface: {width: 1.6, depth: 0.8, height: 0.74, colour: "#c9a878"}
camera: {position: [0.0, -1.45, 1.2], look_at: [0.0, 0.0, 0.0], fov_degrees: 50}
objects:
  - {id: monitor,  name: computer monitor, label: Monitor,  mesh: {builder: monitor},       size: [0.56, 0.22, 0.45], colour: "#1f1f22"}
  - {id: keyboard, name: keyboard,         label: Keyboard, mesh: {builder: keyboard},      size: [0.44, 0.14, 0.03], colour: "#2c2c30", shape: box}
  - {id: mouse,    name: computer mouse,   label: Mouse,    mesh: {builder: mouse},         size: [0.065, 0.11, 0.04], colour: "#3a3a3f"}
  - {id: computer, name: desktop computer, label: Desktop computer, mesh: {builder: desktop_tower}, size: [0.19, 0.42, 0.42], colour: "#c8c8cc", shape: box}
  - {id: lamp,     name: desk lamp,        label: Lamp,     mesh: {builder: lamp},          size: [0.22, 0.13, 0.36], colour: "#e0b030"}
  - {id: notepad,  name: notepad,          label: Notepad,  mesh: {builder: notepad},       size: [0.15, 0.21, 0.012], colour: "#f3e27a", shape: box}
  - {id: pencil,   name: pencil,           label: Pencil,   mesh: {builder: pencil},        size: [0.008, 0.175, 0.008], colour: "#e8a317"}
  - {id: pen,      name: pen,              label: Pen,      mesh: {builder: pen},           size: [0.012, 0.14, 0.012], colour: "#1f3fbf"}
  - {id: mug,      name: coffee mug,       label: Mug,      mesh: {builder: mug},           size: [0.12, 0.085, 0.095], colour: "#b03030"}
  - {id: books,    name: books,            label: Books,    mesh: {builder: books},         size: [0.17, 0.24, 0.12], colour: "#3a6ea5", shape: box}
  - {id: laptop,   name: laptop,           label: Laptop,   mesh: {builder: laptop},        size: [0.33, 0.25, 0.22], colour: "#9a9ca3", held_out: true}
