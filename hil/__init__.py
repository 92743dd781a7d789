"""Software-/hardware-in-the-loop: tracked-vehicle plant model, SIL harness, HIL bench."""
