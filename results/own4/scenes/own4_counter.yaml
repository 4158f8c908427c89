id: own4_counter
title: Kitchen counter
kind: real
instructions: Put the things on the counter where you would keep them.
surface: {width: 1.2, depth: 0.6, height: 0.9, legs: false, colour: "#d8d2c4"}
objects:
  - {id: kettle, name: electric kettle, label: Kettle, mesh: {builder: bottle}, size: [0.17, 0.15, 0.24], shape: cylinder}
  - {id: mug, name: coffee mug, label: Mug, mesh: {builder: mug}, size: [0.12, 0.09, 0.1], colour: "#2a6fb0"}
  - {id: glass, name: water glass, label: Glass, mesh: {builder: glass}, size: [0.07, 0.07, 0.12], shape: cylinder}
  - {id: plate, name: dinner plate, label: Plate, mesh: {builder: plate}, size: [0.25, 0.25, 0.02], shape: cylinder, colour: "#f4f4f0"}
  - {id: bowl, name: cereal bowl, label: Bowl, mesh: {builder: bowl}, size: [0.15, 0.15, 0.07], shape: cylinder}
  - {id: jar, name: jam jar, label: Jam jar, mesh: {builder: glass}, size: [0.08, 0.08, 0.1], shape: cylinder, colour: "#b03030"}
  - {id: toaster, name: toaster, label: Toaster, mesh: {builder: box}, size: [0.27, 0.16, 0.19], shape: box, colour: "#b0b0b0", held_out: true}
