"""Training of scenecast's models: SIMP (upper module) and the CVAE motion models (lower
module), from the arrays `scenecast prepare` wrote, exported to ONNX for the Rust service.
Features are never recomputed here: the Rust `features` module is their only definition."""
