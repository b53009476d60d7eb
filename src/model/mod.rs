//! Checkpoint loading (model.safetensors + model.json) and the float64 forward pass.
