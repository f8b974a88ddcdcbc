//! API tests of adds-metrics: toolbox golden values, metric laws (proptest), report schema, BOP rows.

mod common;

mod auc;
mod bop;
mod pose_error;
mod report;
mod segmentation;
