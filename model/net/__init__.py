"""The network and its export: dependency graphs and FDAM, the SAR transformer, the complete
fill module that is scripted into the add-on's TorchScript file."""
