"""``stars_phase``: pose from detected star lists by linear regression on equivariant phase features.

Why it works.  In the seed's rig (two cameras on the probe's +-b3 axis, the attitude a yaw about it)
a yaw turns both star fields about their image centres (the top one way, the bottom the other), and
a position moves each field by a shift proportional to the position (parallax on the star sphere,
slightly larger toward the edge of the field).  Both act on *phases*:

- **Yaw.**  For ordered pairs of the ``PAIR_STARS`` brightest stars (brighter first) of a camera,
  with direction angle psi and separation s, the harmonics ``H_bm = sum w_b(s) exp(i m psi)``
  (Gaussian separation bands b, harmonics m = 1..M) do not change when the field shifts, and a yaw
  multiplies them by ``exp(+-i m yaw)``.  For each m a complex linear readout (widely linear: it
  reads H and its conjugate, so no sign convention is assumed) is fitted by ridge regression to
  ``exp(i m yaw)``; the phases of the M readouts are unwrapped from m = 1 (coarse, unambiguous over
  360 degrees) to m = M (fine): yaw to M times the precision of one harmonic.
- **Position.**  Each field is turned back by the yaw (during fitting the label's, at prediction
  the estimate's), so that its axes are the world's.  The field's Fourier coefficients at
  wavenumbers kappa along each axis, ``G_k = sum_j exp(i kappa_k X_j)``, are multiplied by
  ``exp(-i kappa_k shift)`` when the field shifts.  For a ladder of position wavenumbers
  q = 2, 4, ..., 64 (in units of the position range) a readout of the ``SELECT`` best-correlated
  coefficients is fitted by ridge regression to ``exp(i q x / R)``; unwrapping the ladder gives
  x / R (and z / R from the other axis) to 1/64 of a single phase's precision.

How far each ladder goes is learned too: a rung is used only while the generalised cross-validation
estimate of its readout's error says the next one still unwraps, so a weaker position signal (a
larger star sphere) stops the ladder early and no signal at all (the real sky's star distances)
gives the training mean position rather than a confident wrong one.

What is learned: every readout weight, the choice of wavenumbers and the ladders' lengths, from the
training pairs and their labels only (no catalogue, no camera model, no star distance); nothing is fitted at
prediction time.  What is built in: that yaw is a rotation of each field and position a shift of
it, and which way each camera's image axes face on the probe (to turn a field back by a yaw), i.e.
the seed rig's geometry; not the focal length, the star distances or the sky.  Training is closed-form: the normal equations are summed over
every training sample the trainer passes (each epoch of ``--online`` data adds fresh samples; a
fixed folder gives the same solution every epoch) and solved at the end of each epoch.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn

from trainer.errors import TrainerError

PAIR_STARS = 64
"""Brightest detections per camera whose ordered pairs feed the yaw harmonics."""
BANDS = torch.linspace(0.03, 2.0, 24, dtype=torch.float64)
"""Centres of the Gaussian separation bands, in image half-widths."""
HARMONICS = 64
"""Yaw harmonics m = 1..HARMONICS."""
KAPPA = torch.linspace(2.0, 600.0, 300, dtype=torch.float64)
"""Wavenumbers of the field's Fourier coefficients, radians per image half-width."""
LADDER = (2.0, 4.0, 8.0, 16.0, 32.0, 64.0)
"""Position wavenumbers q, radians per position range: exp(i q x / R) is fitted for each."""
SELECT = 200
"""Fourier coefficients each position readout reads (the best-correlated on the training data)."""
MAX_RESIDUAL = 0.25
"""A rung of a ladder (a yaw harmonic, a position wavenumber) is used only while the generalised
cross-validation estimate of its readout's mean |z - y|^2 stays below this (about 0.5 rad), so the next,
twice as fine rung still unwraps; where the first position rung fails (no position signal, e.g. the
real sky's star distances) the position is the training mean."""
RIDGE_YAW = 1e-4
RIDGE_POSITION = 1e-2
"""Ridge penalties, relative to the mean diagonal of the normal matrix."""
CHUNK = 16
"""Samples per feature chunk (bounds the memory of the (N, 2, stars, features) temporaries)."""


def _unwrap(phases: torch.Tensor, ladder: torch.Tensor) -> torch.Tensor:
    """(N, L) phases of exp(i q_l t) for increasing q_l -> t, each step choosing the branch nearest the last."""
    est = phases[:, 0] / ladder[0]
    for i in range(1, ladder.numel()):
        q = ladder[i]
        turns = torch.round((est * q - phases[:, i]) / (2 * math.pi))
        est = (phases[:, i] + 2 * math.pi * turns) / q
    return est


def _ridge(gram: torch.Tensor, cross: torch.Tensor, ridge: float, n: float) -> tuple[torch.Tensor, float]:
    """Ridge solution of a unit-modulus target from its normal equations, and its generalised cross-validation
    error (Golub, Heath & Wahba 1979): the training mean |x.w - y|^2 / (1 - df/n)^2, df = tr(G (G + lam)^-1),
    an estimate of the error on new samples that, unlike the training residual, grows when the readout
    has as many weights as there are samples."""
    lam = ridge * gram.diagonal().real.mean().clamp_min(1e-12)
    w = torch.linalg.solve(gram + lam * torch.eye(gram.shape[0], dtype=gram.dtype, device=gram.device), cross)
    rss = max(n - 2.0 * float(torch.vdot(w, cross).real) + float(torch.vdot(w, gram @ w).real), 0.0)
    mu = torch.linalg.eigvalsh(gram).clamp_min(0)
    df = float((mu / (mu + lam)).sum())
    return w, (rss / n) / max(1.0 - df / n, 1e-6) ** 2 if df < n else float("inf")


class StarPhase(nn.Module):
    """Ridge readouts of rotation- and shift-equivariant phase features of two star lists (module docstring)."""

    closed_form = True
    """Trained by :meth:`accumulate` and :meth:`solve`, not by gradient steps."""

    def __init__(self, outputs: int):
        super().__init__()
        if outputs != 4:
            raise TrainerError("--arch stars_phase: predicts (x, z, yaw) of the seed's rig; use --target yaw")
        self.register_buffer("bands", BANDS.clone())
        self.register_buffer("kappa", KAPPA.clone())
        self.register_buffer("ladder", torch.tensor(LADDER, dtype=torch.float64))
        nyaw, npos = 4 * BANDS.numel(), 4 * KAPPA.numel()
        half = npos // 2  # the coefficients themselves; the other half are their conjugates
        q = len(LADDER)
        # sufficient statistics of the ridge fits (float64, complex): sums over the training samples
        self.register_buffer("yaw_gram", torch.zeros(HARMONICS, nyaw, nyaw, dtype=torch.complex128))
        self.register_buffer("yaw_cross", torch.zeros(HARMONICS, nyaw, dtype=torch.complex128))
        # the normal matrix of [G, conj G] is [[H, conj S], [S, conj H]] with H = sum G^H G and S = sum G^T G,
        # so only H and S are kept (half the memory of the whole matrix)
        self.register_buffer("pos_herm", torch.zeros(2, half, half, dtype=torch.complex128))
        self.register_buffer("pos_sym", torch.zeros(2, half, half, dtype=torch.complex128))
        self.register_buffer("pos_cross", torch.zeros(2, q, npos, dtype=torch.complex128))
        self.register_buffer("pos_abs", torch.zeros(2, half, dtype=torch.float64))
        self.register_buffer("pos_sum", torch.zeros(2, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        # the fitted readouts (parameters without gradients, so optimisers and checkpoints treat them as weights)
        self.yaw_w = nn.Parameter(torch.zeros(HARMONICS, nyaw, dtype=torch.complex128), requires_grad=False)
        self.pos_w = nn.Parameter(torch.zeros(2, q, SELECT, dtype=torch.complex128), requires_grad=False)
        self.register_buffer("pos_sel", torch.zeros(2, q, SELECT, dtype=torch.long))
        self.register_buffer("yaw_rungs", torch.zeros((), dtype=torch.long))
        self.register_buffer("pos_rungs", torch.zeros(2, dtype=torch.long))
        self.register_buffer("pos_mean", torch.zeros(2, dtype=torch.float64))
        self.register_buffer("solved", torch.zeros((), dtype=torch.bool))

    # ---- features -------------------------------------------------------------------------------------
    def yaw_features(self, stars: torch.Tensor) -> torch.Tensor:
        """(N, 2, K, 4) star lists -> (N, HARMONICS, 4 * bands) normalised pair harmonics (H and conj H)."""
        s = stars[:, :, :PAIR_STARS].to(torch.float32)
        p = s.shape[2]
        iu, ju = torch.triu_indices(p, p, 1, device=s.device)
        du = s[:, :, ju, 0] - s[:, :, iu, 0]
        dv = s[:, :, ju, 1] - s[:, :, iu, 1]
        ok = s[:, :, iu, 3] * s[:, :, ju, 3]
        sep, psi = torch.hypot(du, dv), torch.atan2(dv, du)
        bands = self.bands.to(torch.float32)
        wb = torch.exp(-0.5 * ((sep[..., None] - bands) / (bands[1] - bands[0])) ** 2) * ok[..., None]  # (N, 2, P, B)
        m = torch.arange(1, HARMONICS + 1, device=s.device, dtype=torch.float32)
        e = torch.polar(torch.ones_like(psi)[..., None].expand(*psi.shape, HARMONICS), psi[..., None] * m)
        h = torch.einsum("ncpb,ncpm->nmcb", wb.to(torch.complex64), e).flatten(2).to(torch.complex128)  # (N, M, 2B)
        h = torch.cat([h, h.conj()], dim=-1)
        return h / (h.abs().sum(-1, keepdim=True) + 1e-12) * h.shape[-1]

    def position_features(self, stars: torch.Tensor, cos_yaw: torch.Tensor, sin_yaw: torch.Tensor) -> torch.Tensor:
        """(N, 2, K, 4) star lists turned back by yaw -> (N, 2 axes, 2 cameras x kappa) Fourier coefficients.

        Star-list coordinates are (u right, v down) in image half-widths.  Top camera: image right = b2,
        up = b1; bottom: right = -b2, up = b1 (README, Frames and conventions); so the world axes are
        top X = -u sin - v cos, Y = u cos - v sin; bottom X = u sin - v cos, Y = -u cos - v sin.
        """
        s = stars.to(torch.float32)
        u, v, valid = s[..., 0], s[..., 1], s[..., 3]
        c, sn = cos_yaw.to(torch.float32)[:, None], sin_yaw.to(torch.float32)[:, None]
        X = torch.stack([-u[:, 0] * sn - v[:, 0] * c, u[:, 1] * sn - v[:, 1] * c], 1)
        Y = torch.stack([u[:, 0] * c - v[:, 0] * sn, -u[:, 1] * c - v[:, 1] * sn], 1)
        out = []
        for axis in (X, Y):
            ph = axis[..., None] * self.kappa.to(torch.float32)  # (N, 2, K, Q)
            w = valid[..., None]
            g = torch.complex((w * torch.cos(ph)).sum(2), (w * torch.sin(ph)).sum(2)).flatten(1).to(torch.complex128)
            out.append(g)
        return torch.stack(out, 1)

    def _position_gram(self, axis: int) -> torch.Tensor:
        """The whole normal matrix of [G, conj G] along one axis, from H and S."""
        h, s = self.pos_herm[axis], self.pos_sym[axis]
        return torch.cat([torch.cat([h, s.conj()], 1), torch.cat([s, h.conj()], 1)], 0)

    # ---- training -----------------------------------------------------------------------------------
    @torch.no_grad()
    def accumulate(self, stars: torch.Tensor, targets: torch.Tensor) -> None:
        """Add a batch's normal equations: star lists (N, 2, K, 4), targets (N, 4) = (x/R, z/R, cos, sin yaw)."""
        for a in range(0, stars.shape[0], CHUNK):
            s, t = stars[a:a + CHUNK], targets[a:a + CHUNK].to(torch.float64)
            yaw = torch.atan2(t[:, 3], t[:, 2])
            h = self.yaw_features(s)  # (n, M, F)
            m = torch.arange(1, HARMONICS + 1, device=s.device, dtype=torch.float64)
            y = torch.polar(torch.ones_like(yaw)[:, None].expand(-1, HARMONICS), yaw[:, None] * m)  # (n, M)
            self.yaw_gram += torch.einsum("nmf,nmg->mfg", h.conj(), h)
            self.yaw_cross += torch.einsum("nmf,nm->mf", h.conj(), y)
            g = self.position_features(s, t[:, 2], t[:, 3])  # (n, 2, F/2)
            pos = t[:, :2]  # x/R, z/R
            yq = torch.polar(torch.ones(pos.shape + (self.ladder.numel(),), dtype=torch.float64, device=s.device),
                             pos[..., None] * self.ladder)  # (n, 2, L)
            self.pos_herm += torch.einsum("naf,nag->afg", g.conj(), g)
            self.pos_sym += torch.einsum("naf,nag->afg", g, g)
            self.pos_cross += torch.einsum("naf,nal->alf", torch.cat([g, g.conj()], -1).conj(), yq)
            self.pos_abs += g.abs().sum(0)
            self.pos_sum += pos.sum(0)
            self.count += s.shape[0]

    @torch.no_grad()
    def solve(self) -> None:
        """Ridge-solve every readout from the summed normal equations (nothing to do before any sample)."""
        if float(self.count) == 0:
            return
        n = float(self.count)
        rungs = 0
        for m in range(HARMONICS):
            w, err = _ridge(self.yaw_gram[m], self.yaw_cross[m], RIDGE_YAW, n)
            self.yaw_w[m] = w
            if rungs == m and err < MAX_RESIDUAL:
                rungs = m + 1
        self.yaw_rungs.fill_(max(rungs, 1))
        for a in range(2):
            rungs = 0
            gram = self._position_gram(a)
            absolute = torch.cat([self.pos_abs[a], self.pos_abs[a]])
            for i in range(self.ladder.numel()):
                corr = self.pos_cross[a, i].abs() / (absolute + 1e-12)
                sel = torch.argsort(corr, descending=True)[:SELECT]
                w, err = _ridge(gram[sel][:, sel], self.pos_cross[a, i, sel], RIDGE_POSITION, n)
                self.pos_sel[a, i] = sel
                self.pos_w[a, i] = w
                if rungs == i and err < MAX_RESIDUAL:
                    rungs = i + 1
            self.pos_rungs[a] = rungs
        self.pos_mean.copy_(self.pos_sum / n)
        self.solved.fill_(True)

    def rungs(self) -> dict[str, int]:
        """How many rungs of each ladder the fit uses: yaw harmonics, and the x and z position wavenumbers."""
        return {"yaw": int(self.yaw_rungs), "x": int(self.pos_rungs[0]), "z": int(self.pos_rungs[1])}

    # ---- prediction -----------------------------------------------------------------------------------
    def forward(self, stars: torch.Tensor) -> torch.Tensor:
        """(N, 2, K, 4) star lists -> (N, 4) encoded targets (x/R, z/R, cos yaw, sin yaw); zeros before any fit."""
        if not bool(self.solved):
            return torch.zeros(stars.shape[0], 4, dtype=torch.float32, device=stars.device)
        outs = []
        with torch.no_grad():
            for a in range(0, stars.shape[0], CHUNK):
                s = stars[a:a + CHUNK]
                h = self.yaw_features(s)
                z = torch.einsum("nmf,mf->nm", h, self.yaw_w)
                m = torch.arange(1, HARMONICS + 1, device=s.device, dtype=torch.float64)
                r = int(self.yaw_rungs)
                yaw = _unwrap(torch.angle(z[:, :r]), m[:r])
                c, sn = torch.cos(yaw), torch.sin(yaw)
                g = self.position_features(s, c, sn)
                g = torch.cat([g, g.conj()], -1)  # (n, 2, F)
                pos = []
                for ax in range(2):
                    r = int(self.pos_rungs[ax])
                    if r == 0:  # no position signal in the training data: its mean
                        pos.append(self.pos_mean[ax].expand(s.shape[0]))
                        continue
                    picked = g[:, ax, self.pos_sel[ax, :r]]  # (n, r, SELECT)
                    zq = torch.einsum("nls,ls->nl", picked, self.pos_w[ax, :r])
                    pos.append(_unwrap(torch.angle(zq), self.ladder[:r]))
                outs.append(torch.stack([pos[0], pos[1], c, sn], 1).to(torch.float32))
        return torch.cat(outs)
