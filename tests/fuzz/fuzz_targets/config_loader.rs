//! The configuration loader: the daemon's TOML (every flight section, the
//! operator section) and what it turns into (the link's connection and
//! `LinkConfig`, the operator server's validated settings).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(config) = mxd_core::config::Config::from_toml_str(text) {
        let _ = mxd_link::ConnectionSpec::parse(&config.link.connection);
        let _ = mxd_link::LinkConfig::from_section(&config.link);
        let _ = config.mission_limits();
    }
    if let Ok(section) = mxd_operator::config::OperatorSection::from_toml_str(text) {
        let _ = section.validate();
    }
    let _ = mxd_link::ConnectionSpec::parse(text);
});
