"""Regression: the same tensors and metadata give the same safetensors bytes.

safetensors writes `__metadata__` from a hash map; without `canonical_header` two saves of
one checkpoint differed in key order (seen on the shipped models and the CI model).
"""

import hashlib

import torch
from safetensors.torch import load_file, save_file

from ustar_train.export import canonical_header


def test_safetensors_bytes_do_not_depend_on_hash_order(tmp_path):
    digests = set()
    for i in range(12):
        p = tmp_path / f"{i}.safetensors"
        tensors = {"gru.weight_ih_l0": torch.arange(6.0).reshape(2, 3), "tau_logit": torch.tensor([0.1])}
        save_file(tensors, str(p), metadata={"format": "ustar-checkpoint", "format_version": "1"})
        canonical_header(p)
        digests.add(hashlib.sha256(p.read_bytes()).hexdigest())
        assert torch.equal(load_file(str(p))["gru.weight_ih_l0"], tensors["gru.weight_ih_l0"])
    assert len(digests) == 1
