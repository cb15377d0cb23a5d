"""kinehand training: the PyTorch twin of the Rust hand model (FKINE, joint limits, losses).

The Rust crate `kinehand-hand` (hand/src) is the ground truth; `fkine.py` mirrors it exactly
and `export_fkine.py` writes the TorchScript module the Rust side checks against itself.
"""
