//! API tests of quat-agg: the laws of every aggregation as property tests, degenerate input, and names.

mod strategies;

mod laws;
mod methods;
mod ransac;
mod spec;
