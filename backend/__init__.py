"""The operator backend: kinematics, WDLS inverse kinematics, planning, touch pose
estimation and the control loop that drives the UW3 controller over CAN.

It imports `protocol` and never `emulator`: it shares nothing with the arm but the bus
and the camera streams.
"""
