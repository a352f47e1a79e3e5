"""The rig's benchmarks (`uw3hil bench`, rig/bench/cli.py), one module per section."""
