"""The simulator's bus processes: the world and the camera as Zenoh nodes, and the launcher that
starts the whole stack (router, world, camera, perception, agents) as separate processes."""
