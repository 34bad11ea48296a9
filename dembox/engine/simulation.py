"""The engine seen from Python: owns the arrays, drives the kernels, measures.

No physics here beyond bookkeeping: the kernels in loop.py do the steps.
"""
from __future__ import annotations

import numpy as np

from ..model import CONTACT_FIELDS, STATE_FIELDS, ContactBuffer, Model, Pairs, State
from . import loop
from .detection import KIND_NAMES

MIN_CONTACT_CAPACITY = 256
MIN_PAIR_CAPACITY = 256


class EngineError(RuntimeError):
    """The run cannot go on (non-finite values, energy growth)."""


def _contact_buffer(capacity: int) -> ContactBuffer:
    return ContactBuffer(
        body_i=np.zeros(capacity, np.int64), body_j=np.zeros(capacity, np.int64),
        key=np.zeros(capacity, np.int64), kind=np.zeros(capacity, np.int64),
        feature_i=np.zeros(capacity, np.int64), feature_j=np.zeros(capacity, np.int64),
        point=np.zeros((capacity, 3)), normal=np.zeros((capacity, 3)), overlap=np.zeros(capacity),
        fn=np.zeros(capacity), ft=np.zeros((capacity, 3)))


def _grow_contacts(cb: ContactBuffer, n: int, capacity: int) -> ContactBuffer:
    new = _contact_buffer(capacity)
    for name in CONTACT_FIELDS:
        getattr(new, name)[:n] = getattr(cb, name)[:n]
    return new


class Simulation:
    """State of one run: bodies, contacts with their history, Verlet list, energy accumulators."""

    def __init__(self, model: Model):
        self.model = model
        geo = model.geometry
        nb = model.nbody
        nv = geo.body_vertices.shape[0]
        nf = geo.body_normals.shape[0]
        init = model.initial
        self.state = State(
            pos=init["pos"].copy(), quat=init["quat"].copy(), vel=init["vel"].copy(),
            angvel=init["angvel"].copy(), angvel_half=np.zeros((nb, 3)), angmom=np.zeros((nb, 3)),
            acc=np.zeros((nb, 3)), angacc=np.zeros((nb, 3)), force=np.zeros((nb, 3)),
            torque=np.zeros((nb, 3)), rot=np.zeros((nb, 3, 3)), world_vertices=np.zeros((nv, 3)),
            world_normals=np.zeros((nf, 3)))
        cap = max(MIN_CONTACT_CAPACITY, 32 * model.nfree)
        self.buffers = (_contact_buffer(cap), _contact_buffer(cap))
        pcap = max(MIN_PAIR_CAPACITY, 8 * model.nfree)
        self.pairs = Pairs(pair_i=np.zeros(pcap, np.int64), pair_j=np.zeros(pcap, np.int64),
                           ref_pos=np.zeros((nb, 3)))
        # counts = [n_contacts, n_pairs, index of the buffer holding the current contacts, step, rebuilds]
        self.counts = np.zeros(5, np.int64)
        self.energy_acc = np.zeros(loop.N_ENERGY_ACC)
        max_edges = int(np.max(np.diff(geo.edge_start))) if nb else 0
        self.scratch = np.zeros(2 * max(max_edges, 1), np.int64)
        self.dt = model.time_step.dt
        self.skin = model.skin
        self.initial_energy = None

    # ------------------------------------------------------------------ running
    @property
    def step(self) -> int:
        return int(self.counts[3])

    @property
    def time(self) -> float:
        return self.step * self.dt

    def initialise(self) -> None:
        geo = self.model.geometry
        st = self.state
        from ..shapes import quat_to_matrix
        for b in range(self.model.nfree):  # L = R I* R^T w
            R = quat_to_matrix(st.quat[b])
            st.angmom[b] = R @ (geo.inertia[b] * (R.T @ st.angvel[b]))
        while True:
            status = loop.initialise(geo, self.model.law, st, self.pairs, self.buffers, self.counts,
                                     self.model.gravity, self.skin, self.energy_acc, self.scratch)
            if status == loop.STATUS_OK:
                break
            self._grow(status, after_overflow=True)
        self.initial_energy = self.energies()

    def _grow(self, status: int, after_overflow: bool = False) -> None:
        if status == loop.STATUS_GROW_CONTACTS:
            n = int(self.counts[0]) if not after_overflow else 0
            cap = 2 * self.buffers[0].body_i.shape[0]
            self.buffers = tuple(_grow_contacts(b, n, cap) for b in self.buffers)
        elif status == loop.STATUS_GROW_PAIRS:
            n = int(self.counts[1])
            cap = 2 * self.pairs.pair_i.shape[0]
            pi = np.zeros(cap, np.int64)
            pj = np.zeros(cap, np.int64)
            if not after_overflow:
                pi[:n] = self.pairs.pair_i[:n]
                pj[:n] = self.pairs.pair_j[:n]
            else:
                self.counts[1] = -1
            self.pairs = Pairs(pair_i=pi, pair_j=pj, ref_pos=self.pairs.ref_pos)
        else:
            raise AssertionError(status)

    def advance(self, n_steps: int) -> None:
        """Advance exactly n_steps steps (growing buffers as needed)."""
        remaining = int(n_steps)
        while remaining > 0:
            status, done = loop.advance(self.model.geometry, self.model.law, self.state, self.pairs,
                                        self.buffers, self.counts, self.model.gravity, self.dt,
                                        self.skin, remaining, self.energy_acc, self.scratch)
            remaining -= done
            if status == loop.STATUS_OK:
                continue
            if status == loop.STATUS_NONFINITE:
                raise EngineError(
                    f"non-finite position or velocity at step {self.step} (t = {self.time:.6g} s): "
                    "the time step is too large for the stiffness, or bodies overlap deeply")
            self._grow(status)

    # ------------------------------------------------------------------ measuring
    def contacts(self) -> dict:
        """The current contacts (copies), sorted by (i, j, key)."""
        n = int(self.counts[0])
        cb = self.buffers[int(self.counts[2])]
        return {name: getattr(cb, name)[:n].copy() for name in CONTACT_FIELDS}

    def energies(self) -> dict:
        """Energy terms (J) at the current step; definitions in docs/physics.md."""
        m = self.model
        geo = m.geometry
        nfree = m.nfree
        st = self.state
        mass = geo.mass[:nfree]
        vel = st.vel[:nfree]
        e = {}
        e["kinetic_translational"] = float(0.5 * np.sum(mass * np.einsum("ij,ij->i", vel, vel)))
        e["kinetic_rotational"] = float(0.5 * np.sum(np.einsum("ij,ij->i", st.angvel[:nfree],
                                                               st.angmom[:nfree])))
        e["potential"] = float(-np.sum(mass * (st.pos[:nfree] @ m.gravity)))
        c = self.contacts()
        mi = geo.material[c["body_i"]]
        mj = geo.material[c["body_j"]]
        kn = m.law.kn[mi, mj]
        en2 = m.law.en2[mi, mj]
        kt = m.law.kt[mi, mj]
        en = 0.5 * en2 * kn * c["overlap"] ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            et = np.where(kt > 0, np.einsum("ij,ij->i", c["ft"], c["ft"]) / (2.0 * np.where(kt > 0, kt, 1.0)), 0.0)
        support = c["body_j"] >= nfree
        e["elastic_normal_body_body"] = float(np.sum(en[~support]))
        e["elastic_normal_body_support"] = float(np.sum(en[support]))
        e["elastic_tangential_body_body"] = float(np.sum(et[~support]))
        e["elastic_tangential_body_support"] = float(np.sum(et[support]))
        acc = self.energy_acc
        e["dissipated_normal_body_body"] = float(acc[loop.E_DISS_NORMAL_BB])
        e["dissipated_normal_body_support"] = float(acc[loop.E_DISS_NORMAL_BS])
        e["dissipated_friction_body_body"] = float(acc[loop.E_DISS_FRICTION_BB])
        e["dissipated_friction_body_support"] = float(acc[loop.E_DISS_FRICTION_BS])
        e["kinetic"] = e["kinetic_translational"] + e["kinetic_rotational"]
        e["elastic"] = sum(e[k] for k in e if k.startswith("elastic_"))
        e["dissipated"] = sum(e[k] for k in e if k.startswith("dissipated_"))
        e["total"] = e["kinetic"] + e["potential"] + e["elastic"] + e["dissipated"]
        return e

    def contact_counts(self) -> dict:
        c = self.contacts()
        support = c["body_j"] >= self.model.nfree
        out = {"body_body": int(np.sum(~support)), "body_support": int(np.sum(support))}
        for kind, name in KIND_NAMES.items():
            out[name.replace("-", "_")] = int(np.sum(c["kind"] == kind))
        out["max_overlap"] = float(np.max(c["overlap"])) if c["overlap"].size else 0.0
        return out

    def check_energy(self, tolerance: float = 0.05) -> None:
        """Stop the run when the mechanical energy grows beyond what gravity supplied.

        With only dissipative contacts, KE + PE + elastic can never exceed its
        initial value; we allow `tolerance` of the energy scale (initial kinetic
        and elastic energy, the potential energy released so far and the weight
        of the bodies times their size) before calling it an instability."""
        e = self.energies()
        e0 = self.initial_energy
        mech = e["kinetic"] + e["potential"] + e["elastic"]
        mech0 = e0["kinetic"] + e0["potential"] + e0["elastic"]
        geo = self.model.geometry
        nfree = self.model.nfree
        size_scale = float(np.sum(geo.mass[:nfree] * np.linalg.norm(self.model.gravity)
                                  * (geo.core_radius[:nfree] + geo.radius[:nfree])))
        scale = (e0["kinetic"] + e0["elastic"] + max(e0["potential"] - e["potential"], 0.0)
                 + size_scale + 1e-300)
        if mech - mech0 > tolerance * scale:
            raise EngineError(
                f"the mechanical energy grew by {mech - mech0:.4g} J by t = {self.time:.6g} s, "
                f"more than {tolerance:.0%} of the {scale:.4g} J the bodies could have gained: the run is unstable; "
                "lower dt (or use dt = \"auto\") or the stiffness")

    # ------------------------------------------------------------------ checkpoints
    def checkpoint(self) -> dict:
        st = self.state
        out = {name: getattr(st, name).copy() for name in STATE_FIELDS}
        for name, arr in self.contacts().items():
            out["contact_" + name] = arr
        n_pairs = int(self.counts[1])
        out["pair_i"] = self.pairs.pair_i[:n_pairs].copy()
        out["pair_j"] = self.pairs.pair_j[:n_pairs].copy()
        out["pair_ref_pos"] = self.pairs.ref_pos.copy()
        out["counts"] = self.counts.copy()
        out["energy_acc"] = self.energy_acc.copy()
        out["initial_energy"] = np.array([self.initial_energy[k] for k in sorted(self.initial_energy)])
        out["step"] = int(self.counts[3])
        out["time"] = float(self.time)
        out["dt"] = float(self.dt)
        return out

    def restore(self, ckpt: dict) -> None:
        st = self.state
        for name in STATE_FIELDS:
            getattr(st, name)[...] = ckpt[name]
        n = int(np.asarray(ckpt["contact_body_i"]).shape[0])
        cap = self.buffers[0].body_i.shape[0]
        while cap < 2 * n + 1:
            cap *= 2
        self.buffers = (_contact_buffer(cap), _contact_buffer(cap))
        self.counts[...] = ckpt["counts"]
        cur = self.buffers[int(self.counts[2])]
        for name in CONTACT_FIELDS:
            getattr(cur, name)[:n] = ckpt["contact_" + name]
        n_pairs = int(np.asarray(ckpt["pair_i"]).shape[0])
        pcap = self.pairs.pair_i.shape[0]
        while pcap < 2 * n_pairs + 1:
            pcap *= 2
        self.pairs = Pairs(pair_i=np.zeros(pcap, np.int64), pair_j=np.zeros(pcap, np.int64),
                           ref_pos=np.asarray(ckpt["pair_ref_pos"], float).copy())
        self.pairs.pair_i[:n_pairs] = ckpt["pair_i"]
        self.pairs.pair_j[:n_pairs] = ckpt["pair_j"]
        self.energy_acc[...] = ckpt["energy_acc"]
        keys = sorted(self.energies())
        self.initial_energy = dict(zip(keys, (float(x) for x in ckpt["initial_energy"])))
        # rotation matrices and world geometry follow from the restored poses
        loop.update_world_geometry(self.model.geometry, st, 0, self.model.nbody)
        for b in range(self.model.nfree):
            st.angvel_half[b] = st.angvel[b]
