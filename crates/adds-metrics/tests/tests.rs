//! API tests of adds-metrics: toolbox golden values, metric laws (proptest), report schema, BOP rows, BOP19 evaluation, dense quaternion diagnostics, matching.

mod common;

mod auc;
mod bop;
mod bop19;
mod dense;
mod matching;
mod pose_error;
mod report;
mod segmentation;
