//! Fuzz target: the aggregator's REST request bodies, decoded (serde_json, unknown fields
//! refused) and checked as each route does before it touches state
//! (`boothcap_aggregator::http::fuzzing::check_body`). The first byte picks the route from
//! `ROUTES`, the rest is the body. Any body gives a value or a 4xx error, never a panic or a 500.
#![no_main]

use boothcap_aggregator::http::fuzzing::{ROUTES, check_body};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let Some((&pick, body)) = bytes.split_first() else {
        return;
    };
    let route = ROUTES[usize::from(pick) % ROUTES.len()];
    if let Err(e) = check_body(route, body) {
        assert!(
            e.status.is_client_error(),
            "{route}: {e} for body {:?}",
            String::from_utf8_lossy(body)
        );
    }
});
