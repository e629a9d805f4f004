//! Preprocessing benchmark (next commit).

fn main() {}
