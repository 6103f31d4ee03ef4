"""The PyTorch side of SAR Inbetween: data, graphs and FDAM, network, training, evaluation."""
