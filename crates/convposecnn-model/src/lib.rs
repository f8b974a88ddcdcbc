//! The ConvPoseCNN network in Candle: a VGG16 backbone and three dense heads (segmentation, centre
//! direction and log-depth, one quaternion per class per pixel), its losses and its optimiser.
//!
//! Capellen, Schwarz and Behnke, "ConvPoseCNN: Dense Convolutional 6D Object Pose Estimation",
//! VISAPP 2020. The model takes tensors and knows nothing about files.
