name: tall-centre
obstacles:
- x: 0.0
  y: 0.0
  height: 1.2
  radius: 0.3
drones: grid
evader: grid
