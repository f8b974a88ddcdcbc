//! Readers of the BOP dataset format (bop_toolkit's `docs/bop_datasets_format.md`).
