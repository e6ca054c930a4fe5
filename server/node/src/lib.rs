//! boothcap-node.
