"""deva_ros: emulator and controller of a dielectric-elastomer variable-impedance actuator."""
