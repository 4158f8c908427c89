id: own4_bathroom
title: Bathroom shelf
kind: real
instructions: Put these things away on the bathroom shelf the way you find it tidy.
surface: {width: 1.0, depth: 0.3, height: 1.2, thickness: 0.025, colour: "#eeeeea", legs: false}
objects:
  - {id: toothbrush, name: toothbrush, label: Toothbrush, mesh: {builder: toothbrush}, size: [0.02, 0.19, 0.025], colour: "#3aa0d8"}
  - {id: toothpaste, name: toothpaste, label: Toothpaste, mesh: {builder: tube}, size: [0.045, 0.18, 0.035], colour: "#f0f0f0"}
  - {id: tumbler, name: tumbler, label: Tumbler, mesh: {builder: glass}, size: [0.07, 0.07, 0.10], colour: "#bfe3d0", shape: cylinder}
  - {id: soap, name: bar of soap, label: Soap, mesh: {builder: soap}, size: [0.09, 0.06, 0.03], colour: "#f2c6d6", shape: box}
  - {id: shampoo, name: shampoo bottle, label: Shampoo, mesh: {builder: bottle}, size: [0.07, 0.07, 0.21], colour: "#d98c2b", shape: cylinder}
  - {id: comb, name: comb, label: Comb, mesh: {builder: comb}, size: [0.18, 0.045, 0.006], colour: "#222222"}
  - {id: razor, name: razor, label: Razor, mesh: {builder: razor}, size: [0.04, 0.15, 0.03], colour: "#8a8f99", held_out: true}
