name: low-centre
obstacles:
- x: 0.0
  y: 0.0
  height: 0.6
  radius: 0.3
drones: grid
evader: grid
