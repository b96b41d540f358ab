//! Whole-system tests live in `tests/flights.rs` (the commented index of one
//! test binary) and `tests/util.rs` (its harness); this library is empty.
//! Report folders of the flights are left under `$TMPDIR/mxd-tests/` for
//! inspection.
