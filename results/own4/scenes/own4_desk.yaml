id: own4_desk
title: Study desk
kind: real
instructions: Tidy the desk the way you would work at it.
surface: {width: 1.3, depth: 0.65, height: 0.74}
objects:
  - {id: laptop, name: laptop, label: Laptop, mesh: {builder: laptop}, size: [0.33, 0.23, 0.02], shape: box, colour: "#9aa0a6"}
  - {id: notebook, name: notebook, label: Notebook, mesh: {builder: notepad}, size: [0.15, 0.21, 0.015], shape: box, colour: "#c94f3d"}
  - {id: pen, name: pen, label: Pen, mesh: {builder: pen}, size: [0.14, 0.012, 0.012], colour: "#1d3f8f"}
  - {id: mug, name: coffee mug, label: Mug, mesh: {builder: mug}, size: [0.12, 0.09, 0.1], colour: "#2a6fb0"}
  - {id: lamp, name: desk lamp, label: Lamp, mesh: {builder: lamp}, size: [0.18, 0.18, 0.4]}
  - {id: stapler, name: stapler, label: Stapler, mesh: {builder: box}, size: [0.15, 0.04, 0.05], shape: box, colour: "#202020"}
  - {id: headphones, name: headphones, label: Headphones, mesh: {builder: box}, size: [0.17, 0.15, 0.07], shape: box, colour: "#303030", held_out: true}
