"""The normal-consistent scale of a median absolute deviation, shared by every robust fit
and noise estimate (hysteresis lines, stripe profiles, linear ranges, diagnostics)."""

# σ of a normal distribution per median absolute deviation: 1 / Φ⁻¹(3/4)
MAD_TO_SIGMA = 1.4826
