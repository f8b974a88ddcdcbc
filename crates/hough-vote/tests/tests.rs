//! API tests of hough-vote: a brute-force reference of the original layer, properties and examples.

mod reference;

mod equivalence;
mod examples;
mod validation;
