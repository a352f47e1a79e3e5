"""The control loop as a process of its own, and the station's link to it
(docs/control-loop.md): `server` runs in the loop process, `client` in the station."""
