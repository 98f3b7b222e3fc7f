//! The `granterra` binary.

fn main() {}
