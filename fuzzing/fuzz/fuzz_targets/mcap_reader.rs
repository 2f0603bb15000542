#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| v2xpnp_fuzzing::mcap_reader(data));
