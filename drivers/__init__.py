"""Plants and hardware behind one interface: the simulator, the rig, replay of a recorded run."""
