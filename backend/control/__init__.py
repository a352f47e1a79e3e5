"""The backend's control loop, cut the ros2_control way: hardware (read/write), controllers
(update), a supervisor that picks the active controller, limits enforced before write, and
a manager that runs read -> update -> limits -> write at a fixed rate."""
