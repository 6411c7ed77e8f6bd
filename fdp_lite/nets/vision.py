"""A small CNN encoder for camera observations (RGB 84×84 by default).

Conv(5×5, stride 2) → Conv(3×3, stride 2) → Conv(3×3), each GroupNorm → Mish, then two
read-outs of the last feature map, concatenated: a spatial softmax (the expected image
coordinates of `keypoints` learned feature maps, as in Diffusion Policy's vision encoder) for
*where* things are, and a global average pool for *what* is there (colour, for instance, which
keypoint coordinates alone barely carry). A Linear → LayerNorm maps them to `out_dim` features.

Input (N, C, H, W): uint8 in [0, 255] or float in [0, 1]; it is scaled to [-1, 1] inside.
"""
import torch
from torch import nn


class SpatialSoftmax(nn.Module):
    """(N, C, H, W) → (N, 2C): the softmax-weighted mean (x, y) in [-1, 1] of each channel."""

    def __init__(self):
        super().__init__()
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, x):
        n, c, h, w = x.shape
        attn = torch.softmax(x.flatten(2) / self.log_temperature.exp(), dim=-1)  # (N, C, H·W)
        ys = torch.linspace(-1, 1, h, device=x.device, dtype=x.dtype)
        xs = torch.linspace(-1, 1, w, device=x.device, dtype=x.dtype)
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        grid = torch.stack([grid_x.flatten(), grid_y.flatten()], dim=-1)  # (H·W, 2)
        return (attn @ grid).flatten(1)


class ImageEncoder(nn.Module):
    """images (N, C, H, W) → features (N, out_dim)."""

    def __init__(self, image_shape=(3, 84, 84), out_dim=64, channels=(32, 64, 64), keypoints=32, groups=8):
        super().__init__()
        image_shape = tuple(int(s) for s in image_shape)
        if len(image_shape) != 3 or min(image_shape) < 1:
            raise ValueError(f"image_shape: got {image_shape!r}, expected (C, H, W) of positive integers")
        if image_shape[1] < 16 or image_shape[2] < 16:
            raise ValueError(f"image_shape: got {image_shape!r}, expected H, W >= 16 for this encoder")
        self.image_shape, self.out_dim = image_shape, out_dim
        layers, cin = [], image_shape[0]
        for cout, (kernel, stride) in zip(channels, [(5, 2), (3, 2), (3, 1)] + [(3, 1)] * max(0, len(channels) - 3)):
            layers += [nn.Conv2d(cin, cout, kernel, stride, padding=kernel // 2),
                       nn.GroupNorm(min(groups, cout), cout), nn.Mish()]
            cin = cout
        self.conv = nn.Sequential(*layers)
        self.keypoints = nn.Conv2d(cin, keypoints, 1)
        self.spatial_softmax = SpatialSoftmax()
        self.head = nn.Sequential(nn.Linear(2 * keypoints + cin, out_dim), nn.LayerNorm(out_dim))

    @staticmethod
    def scale(images):
        """uint8 [0, 255] or float [0, 1] → float [-1, 1]."""
        x = images.float() / 255.0 if images.dtype == torch.uint8 else images.float()
        return x * 2.0 - 1.0

    def forward(self, images):
        if images.dim() != 4 or tuple(images.shape[1:]) != self.image_shape:
            raise ValueError(f"image: got shape {tuple(images.shape)}, "
                             f"expected (N, {', '.join(map(str, self.image_shape))})")
        h = self.conv(self.scale(images))
        pooled = h.mean(dim=(-2, -1))
        return self.head(torch.cat([self.spatial_softmax(self.keypoints(h)), pooled], dim=-1))
