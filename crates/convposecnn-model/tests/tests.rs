//! API tests of convposecnn-model, compiled as one binary.

// Synthetic frames, model builders and finite differences shared by the modules below.
mod common;
// Output shapes and input checks of the network.
mod shapes;
// The im2col convolution against candle's conv2d and finite differences.
mod conv_op;
// The fused CPU ops against candle's generic path.
mod fused_ops;
// RoI max-pooling, both paths, against a plain-loop reference of PoseCNN's rules.
mod roi_pool;
// Loss gradients against finite differences, and sign invariances.
mod losses;
// The training forward pass at the ground-truth classes against the dense one.
mod own_class;
// The small preset overfits two synthetic frames.
mod overfit;
// PoseCNN's RoI head overfits them too; checkpoints keep the architectures apart.
mod posecnn;
// Checkpoint round trips and preset checks.
mod checkpoint;
// Loading torchvision-named tensors, and the variable-name snapshot.
mod weights;
// The input normalisations against torchvision's preprocessing and VGG16 conv1 features.
mod torchvision_input;
// The cuda build on a GPU against the CPU (compiled always, run with `--features cuda` only).
mod cuda;
