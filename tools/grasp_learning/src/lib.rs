//! Learned grasp quality for rescue-grasp (issue #10): simulated training data, a small CNN
//! trained with candle on the CPU, and its export for grasp_detection.
//!
//! - [`scenes`]: random scenes in camera ingest's format (object families of a rescue site);
//! - [`truth`]: ground-truth labels of candidates on the true complete surfaces;
//! - [`datagen`]: render with the D435 noise model, run `detect`, label, encode grasp images;
//! - [`train`]: the network in candle, training, export to safetensors;
//! - [`eval`]: accuracy, top-1 precision per scene and ROC AUC.
#![warn(missing_docs)]

pub mod datagen;
pub mod eval;
pub mod scenes;
pub mod train;
pub mod truth;
