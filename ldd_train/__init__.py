"""ldd_train: streams ldd datasets for dynamics pretraining, inverse-dynamics labelling and RL."""
__version__ = "0.1.0"
