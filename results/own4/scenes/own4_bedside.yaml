id: own4_bedside
title: Bedside table
kind: real
instructions: Arrange your bedside table the way you like it.
surface: {width: 0.7, depth: 0.5, height: 0.6}
objects:
  - {id: lamp, name: bedside lamp, label: Lamp, mesh: {builder: lamp}, size: [0.2, 0.18, 0.4]}
  - {id: books, name: books, label: Books, mesh: {builder: books}, size: [0.16, 0.22, 0.08], shape: box}
  - {id: clock, name: alarm clock, label: Alarm clock, mesh: {builder: box}, size: [0.11, 0.06, 0.08], shape: box, colour: "#303030"}
  - {id: glasses, name: reading glasses, label: Glasses, mesh: {builder: box}, size: [0.14, 0.05, 0.03], shape: box, colour: "#5a3d2b"}
  - {id: water, name: water glass, label: Water glass, mesh: {builder: glass}, size: [0.07, 0.07, 0.12], shape: cylinder}
  - {id: phone, name: mobile phone, label: Phone, mesh: {builder: box}, size: [0.07, 0.15, 0.01], shape: box, colour: "#111111", held_out: true}
