# Abstract scene 2 (the paper's "Abstract 2"): spheres and cones in two colours and several
# sizes; the same two-line rule as abstract 1 with different shapes and colours.
id: abstract_2
version: 1
title: "Abstract 2: spheres and cones"
kind: abstract
instructions: >-
  Tidy these objects into two straight lines. Split them either by shape (spheres in one line,
  cones in the other) or by colour (yellow in one line, green in the other): your choice.
surface: {width: 1.2, depth: 1.0, height: 0.75, colour: "#b9b2a6"}
camera: {position: [0.0, -1.25, 1.15], look_at: [0.0, 0.0, 0.0], fov_degrees: 50}
objects:
  - {id: sph_green_s,  name: small green sphere,  label: Small green sphere,  mesh: {builder: sphere}, size: [0.05, 0.05, 0.05], colour: "#2e9e4f", shape: sphere}
  - {id: sph_yellow_m, name: yellow sphere,       label: Yellow sphere,       mesh: {builder: sphere}, size: [0.07, 0.07, 0.07], colour: "#e6c229", shape: sphere}
  - {id: sph_green_l,  name: green sphere,        label: Green sphere,        mesh: {builder: sphere}, size: [0.09, 0.09, 0.09], colour: "#2e9e4f", shape: sphere}
  - {id: sph_yellow_xl, name: large yellow sphere, label: Large yellow sphere, mesh: {builder: sphere}, size: [0.11, 0.11, 0.11], colour: "#e6c229", shape: sphere}
  - {id: cone_yellow_s, name: small yellow cone,  label: Small yellow cone,   mesh: {builder: cone}, size: [0.05, 0.05, 0.08], colour: "#e6c229", shape: cone}
  - {id: cone_green_m, name: green cone,          label: Green cone,          mesh: {builder: cone}, size: [0.07, 0.07, 0.10], colour: "#2e9e4f", shape: cone}
  - {id: cone_yellow_l, name: yellow cone,        label: Yellow cone,         mesh: {builder: cone}, size: [0.09, 0.09, 0.12], colour: "#e6c229", shape: cone}
  - {id: cone_green_xl, name: large green cone,   label: Large green cone,    mesh: {builder: cone}, size: [0.11, 0.11, 0.14], colour: "#2e9e4f", shape: cone}
