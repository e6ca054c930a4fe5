//! boothcap-formats.
