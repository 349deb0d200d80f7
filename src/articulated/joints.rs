//! The joint-state search (filled in below).
