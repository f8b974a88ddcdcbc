//! Fuzz target: checkpoint and safetensors bytes (`checkpoint_from_bytes`, which parses the
//! safetensors header, the metadata, the checksum and every tensor) must never panic, whatever the bytes.
#![no_main]

use candle_core::Device;
use convposecnn_model::{ModelConfig, checkpoint_from_bytes};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = checkpoint_from_bytes(data, &ModelConfig::small(), &Device::Cpu);
    let _ = candle_core::safetensors::load_buffer(data, &Device::Cpu);
});
