"""Training loops, each one readable file: ``pretrain`` (dynamics pretraining)."""
