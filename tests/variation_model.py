"""A tiny SAR model file with a variation code (latent 4), made in the test, so that the latent
path of a seed runs without the training campaign's model."""
from addon_clip import synthetic_bvh

LATENT = 4


def latent_model_file(path, bvh=None):
    """An untrained TorchScript model on the canonical skeleton whose output and code are not
    zero (trained models are not), so that each z moves the generated frames."""
    import torch
    from model.net.build import make_model
    from model.net.export import script
    from model.net.network import SARConfig
    from sar_addon.core.skeleton import Skeleton
    bvh = bvh or synthetic_bvh(path.with_suffix(".bvh"))
    torch.manual_seed(0)
    cfg = SARConfig(joint_dim=4, spatial_layers=1, spatial_heads=1, width=16, layers=1, heads=2,
                    latent=LATENT)
    model = make_model(cfg, Skeleton.from_bvh(bvh)).eval()
    torch.nn.init.normal_(model.net.decoder[2].weight, std=0.3)
    torch.nn.init.normal_(model.net.latent_in, std=1.0)
    script(model).save(str(path))
    return path
