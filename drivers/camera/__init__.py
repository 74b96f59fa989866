"""RGB-D cameras: the protocol, configuration and factory, the seed's segmentation, and a user-file backend."""
