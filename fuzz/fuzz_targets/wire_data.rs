//! Fuzz target: the binary data decoder (`Data::decode`: marker batches, clouds and previews, as
//! a node sends them to the aggregator and as the node's backlog file holds them). Any bytes
//! give a message or an error, never a panic; a message that decodes encodes back to the same
//! bytes.
#![no_main]

use boothcap_protocol::Data;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    if let Ok(data) = Data::decode(bytes) {
        assert!(
            data.encode() == bytes,
            "decode then encode changed the bytes: {data:?}"
        );
    }
});
