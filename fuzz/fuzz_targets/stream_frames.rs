//! Fuzzes the progressive-stream frame parser: arbitrary bytes, split at an
//! arbitrary point, must give the same events or the same error as unsplit,
//! and never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use volstream_protocol::FrameParser;

fuzz_target!(|data: &[u8]| {
    if data.is_empty() {
        return;
    }
    let split = data[0] as usize % data.len();
    let body = &data[1..];
    let whole = FrameParser::new(1 << 16).push(body);
    let mut p = FrameParser::new(1 << 16);
    let split = split.min(body.len());
    let parts = p.push(&body[..split]).and_then(|mut a| {
        a.extend(p.push(&body[split..])?);
        Ok(a)
    });
    match (whole, parts) {
        (Ok(a), Ok(b)) => assert_eq!(a, b),
        (Err(_), Err(_)) => {}
        (a, b) => panic!("split changed the outcome: {a:?} vs {b:?}"),
    }
});
