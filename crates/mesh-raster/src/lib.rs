//! A CPU triangle rasteriser with a z-buffer, free of I/O and of tensors.
