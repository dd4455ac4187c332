"""The physics: the PyBullet world, the quadrotor and its flight controller, the lidar, the
overhead camera and the look of the scene."""
