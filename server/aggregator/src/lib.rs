//! boothcap-aggregator.
