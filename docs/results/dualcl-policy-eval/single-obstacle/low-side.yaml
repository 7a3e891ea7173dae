name: low-side
obstacles:
- x: 0.6
  y: 0.0
  height: 0.6
  radius: 0.3
drones: grid
evader: grid
