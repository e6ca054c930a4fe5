//! boothcap-protocol.
