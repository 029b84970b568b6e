//! The codec on arbitrary bytes: decoding never panics, and whatever decodes is valid and
//! re-encodes to a message that decodes to the same value.
#![no_main]

use dexlink_common::wire::Validate;
use dexlink_common::{decode, encode};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(m) = decode(data) {
        assert!(m.validate().is_ok(), "decoded but invalid: {m:?}");
        let again = encode(&m).expect("a decoded message re-encodes");
        assert_eq!(decode(&again).expect("and decodes again"), m);
    }
});
