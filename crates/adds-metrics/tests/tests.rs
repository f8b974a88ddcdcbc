//! API tests of adds-metrics: toolbox golden values, metric laws (proptest), report schema, BOP rows, dense quaternion diagnostics.

mod common;

mod auc;
mod bop;
mod dense;
mod pose_error;
mod report;
mod segmentation;
