"""Cross-modal recognition: clouds in, labels out.

Equalization, descriptors, transfer learning and classifiers as scikit-learn
estimators; point-cloud I/O and the dataset layout. Imports no other vtac package.
"""
