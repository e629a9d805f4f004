//! `skyweave-detector`: the service shell (coming next commit).

fn main() {}
