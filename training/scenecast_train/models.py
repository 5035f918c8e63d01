"""Networks and losses (paper Section II and III-C; docs/design.md)."""
import copy
import math

import torch
from torch import nn

N_AREAS = 5
KEEP = 4  # 0-based index of the keep area (crates/core/src/areas.rs: Area::Keep = 5)
RAW = 6  # per component: alpha logit, mu_s, mu_t, ln sigma_s, ln sigma_t, pre-tanh rho


class Simp(nn.Module):
    """3 fully connected layers of 400 with tanh, dropout at the end, then the mixture head.
    Works in normalised units; `export_head` folds the units back for the service."""

    def __init__(self, n_features, n_components, hidden=400, dropout=0.1):
        super().__init__()
        self.m = n_components
        layers, w = [], n_features
        for _ in range(3):
            layers += [nn.Linear(w, hidden), nn.Tanh()]
            w = hidden
        layers.append(nn.Dropout(dropout))
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(hidden, N_AREAS + N_AREAS * n_components * RAW)

    def forward(self, x):
        return self.head(self.body(x))


def simp_loss(out, mask, area, y, m, w1, w2):
    """Paper eq. 2: W1 * NLL of the true area's GMM + W2 * cross-entropy of the masked weights.
    `y` is in normalised units; the returned NLL is per row."""
    logits = out[:, :N_AREAS].masked_fill(mask < 0.5, -1e9)
    ce = nn.functional.cross_entropy(logits, area, reduction="none")
    g = out[:, N_AREAS:].view(-1, N_AREAS, m, RAW)
    g = g[torch.arange(len(area)), area]  # [n, m, 6]
    log_alpha = torch.log_softmax(g[..., 0], dim=-1)
    mu_s, mu_t = g[..., 1], g[..., 2]
    ls_s, ls_t = g[..., 3].clamp(-7, 7), g[..., 4].clamp(-7, 7)
    rho = torch.tanh(g[..., 5]).clamp(-0.995, 0.995)
    zs = (y[:, 0:1] - mu_s) / ls_s.exp()
    zt = (y[:, 1:2] - mu_t) / ls_t.exp()
    one = 1 - rho ** 2
    q = (zs ** 2 - 2 * rho * zs * zt + zt ** 2) / one
    log_n = -q / 2 - math.log(2 * math.pi) - ls_s - ls_t - 0.5 * torch.log(one)
    nll = -torch.logsumexp(log_alpha + log_n, dim=-1)
    return w1 * nll + w2 * ce, nll, ce


def mlp(i, hidden, o):
    return nn.Sequential(nn.Linear(i, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, o))


class Cvae(nn.Module):
    """Encoder and decoder of 2 x 128 each, 3 latent variables."""

    def __init__(self, n_cond, n_action=4, latent=3, hidden=128):
        super().__init__()
        self.latent = latent
        self.encoder = mlp(n_cond + n_action, hidden, 2 * latent)
        self.decoder = mlp(n_cond + latent, hidden, n_action)

    def forward(self, cond, action):
        h = self.encoder(torch.cat([cond, action], dim=1))
        mu, logvar = h[:, : self.latent], h[:, self.latent:].clamp(-10, 10)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        return self.decoder(torch.cat([cond, z], dim=1)), mu, logvar


def cvae_loss(recon, action, mu, logvar, weight=None):
    """||Y - Y_hat||^2 + KL(Q(z|X,Y) || N(0, I)), per row, in normalised units; `weight`
    (rows x action columns) weighs the squared errors."""
    err = (recon - action) ** 2
    mse = (err if weight is None else err * weight).sum(dim=1)
    kl = -0.5 * (1 + logvar - mu ** 2 - logvar.exp()).sum(dim=1)
    return mse + kl, mse, kl


class SimpExport(nn.Module):
    """What the service runs: raw features in, raw-unit mixture parameters out."""

    def __init__(self, simp, x_mean, x_std, y_mean, y_std):
        super().__init__()
        self.simp = simp
        self.register_buffer("x_mean", torch.as_tensor(x_mean, dtype=torch.float32))
        self.register_buffer("x_std", torch.as_tensor(x_std, dtype=torch.float32))
        scale = torch.ones(simp.head.out_features)
        shift = torch.zeros(simp.head.out_features)
        for a in range(N_AREAS):
            for k in range(simp.m):
                base = N_AREAS + (a * simp.m + k) * RAW
                scale[base + 1], shift[base + 1] = float(y_std[0]), float(y_mean[0])
                scale[base + 2], shift[base + 2] = float(y_std[1]), float(y_mean[1])
                shift[base + 3] = math.log(float(y_std[0]))
                shift[base + 4] = math.log(float(y_std[1]))
        self.register_buffer("scale", scale)
        self.register_buffer("shift", shift)

    def forward(self, features):
        return self.simp((features - self.x_mean) / self.x_std) * self.scale + self.shift


class DecoderExport(nn.Module):
    """What the service runs: one input row [raw condition, z] in, raw action out. The
    condition's and the action's normalisation are folded into the first and the last layer,
    so the exported graph is Gemm, Tanh, Gemm, Tanh, Gemm: element-wise ops on narrow tensors
    cost the runtime more than their arithmetic (about 5 % of serving time with tract), and
    tract turns a Concat feeding a Gemm into two products and an unfused Add (about 30 %)."""

    def __init__(self, cvae, c_mean, c_std, a_mean, a_std):
        super().__init__()
        dec = copy.deepcopy(cvae.decoder)
        c_mean, c_std, a_mean, a_std = (torch.as_tensor(v, dtype=torch.float64) for v in (c_mean, c_std, a_mean, a_std))
        n = c_mean.shape[0]
        first, last = dec[0], dec[-1]
        with torch.no_grad():
            w = first.weight.double()
            b = first.bias.double() - w[:, :n] @ (c_mean / c_std)
            w[:, :n] = w[:, :n] / c_std
            first.weight.copy_(w.float())
            first.bias.copy_(b.float())
            last.weight.copy_((last.weight.double() * a_std[:, None]).float())
            last.bias.copy_((last.bias.double() * a_std + a_mean).float())
        self.decoder = dec

    def forward(self, cond_z):
        return self.decoder(cond_z)
