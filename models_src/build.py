"""The one builder: a network from its config, the module above both the config and the model.

:mod:`models_src.config` describes networks and imports none; :mod:`models_src.model` and the
nets import the config; this module imports both, so the arrows run one way.
"""

from __future__ import annotations

import dataclasses

from models_src.config import ModelConfig
from models_src.model import EMRModel
from models_src.nets.depth import DepthNet
from models_src.nets.extractor import BasicEncoder, ContextNet, FPNContext
from models_src.nets.resnet import ResNet
from models_src.nets.swin import SwinEncoder
from models_src.nets.update import MaskDecoder, UpdateBlock


def build_model(config: ModelConfig) -> EMRModel:
    """The one builder: :class:`models_src.model.EMRModel` from a config (random init)."""
    d, f, c, u = config.depth, config.feature, config.context, config.update
    if d.encoder == "swin":
        encoder = SwinEncoder(**dataclasses.asdict(d.swin))
    else:
        encoder = ResNet(d.resnet.block, d.resnet.layers, d.resnet.widths, d.resnet.num_stages)
    depth_net = DepthNet(encoder, d.decoder_channels, d.num_bins, d.min_disp, d.max_disp,
                         d.disp_ref_width, d.distill, d.flip_distill)
    fnet = BasicEncoder(f.widths, f.output_dim, f.norm, f.block)
    if c.kind == "fpn":
        trunk = FPNContext(c.resnet.block, c.resnet.layers, c.resnet.widths, c.fpn_dim,
                           4 * u.hidden_dim)
    else:
        trunk = BasicEncoder(c.encoder_widths, 4 * u.hidden_dim, c.norm, c.encoder_block)
    update = UpdateBlock(u.hidden_dim, config.corr.channels, u.corr_dims, u.motion_dim,
                         u.head_dim, u.embedding_dim, u.mask_embedding_dim, u.dilation,
                         grad_clip=u.grad_clip)
    return EMRModel(config=config, depth_net=depth_net, fnet=fnet,
                    cnet=ContextNet(trunk, u.hidden_dim), update_block=update,
                    mask_decoder=MaskDecoder(u.mask_embedding_dim, u.mask_decoder_dim))
