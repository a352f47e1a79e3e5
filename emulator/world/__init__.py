"""The emulated world of the cable gripping task (paper Sec. 5): the ROV's front, the tool
in its bucket, the cable on the seabed, and what the arm's jaw does to them.

`config` (the scene and `validate_scene`), `world` (state and grasp physics), `meshes`
(what the cameras draw), `tasks` (the canonical poses a scripted operator aims at).
The emulator imports this package; it never imports the backend.
"""
