//! boothcap-sim.
