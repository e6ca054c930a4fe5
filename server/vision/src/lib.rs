//! boothcap-vision.
