"""The dive simulator: world, rendering of cameras and sonar, vehicle and sensors."""
