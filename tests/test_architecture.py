"""The step as a pipeline of force terms, laws and protocols as registered plugins, and engine invariants on every device."""

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import warp as wp

import mulchwarp as mw
from mulchwarp import kernels
from mulchwarp.fields import flag_fields

ROOT = Path(__file__).resolve().parents[1]
DEVICES = ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


class ConstantForce:
    """A test force term: a fixed force [N] on some nodes."""

    name = "constant"
    modules = ()

    def __init__(self, model, nodes, force_N):
        f = np.zeros((model.node_count, 3))
        f[nodes] = force_N
        self._f = wp.array(f, dtype=wp.vec3d, device=model.device)

    def eval(self, model, state_in, state_out, control, contacts, node_force, energy, mode, dt_s):
        wp.launch(_add_force, dim=model.node_count, inputs=[self._f], outputs=[node_force], device=model.device)


@wp.kernel
def _add_force(f: wp.array(dtype=wp.vec3d), node_force: wp.array(dtype=wp.vec3d)):
    i = wp.tid()
    node_force[i] = node_force[i] + f[i]


@pytest.mark.parametrize("device", DEVICES)
def test_clamp_reactions_include_every_force_term(make_strip, device):
    """A term's force on clamp nodes shows up, exactly, in the clamp reaction measure() reports."""
    model = make_strip(device=device)
    state = model.state()
    p = model.film.node_pos_m.copy()
    p[:, 0] *= 1.01
    state.node_pos.assign(p)
    plain = mw.Solver(model).measure(state).clamp_force_N["moving"]
    solver = mw.Solver(model)
    nodes = model.clamp_nodes["moving"]
    solver.add_force_term(ConstantForce(model, nodes, (0.0, 2e-3, 0.0)))
    with_term = solver.measure(state).clamp_force_N["moving"]
    assert np.linalg.norm(plain) > 1e-3  # the bonds do pull on the clamp
    np.testing.assert_allclose(with_term - plain, (0.0, -2e-3 * nodes.size, 0.0), rtol=1e-12, atol=1e-15)
    assert [t.name for t in solver.force_terms] == ["bonds", "constant"]


@pytest.mark.parametrize("device", DEVICES)
def test_a_force_term_drives_free_nodes_and_graphs_replay_it(make_strip, device):
    """One step with an extra term moves a free node by dt^2 F / m more; graph replay equals plain steps bit for bit."""
    model = make_strip(device=device)
    free = int(np.flatnonzero(model.node_dof_locked_np == 0)[0])
    dt = 0.5 * model.stable_time_step()
    results = []
    for graph_steps in (50, 7):
        solver = mw.Solver(model, graph_steps=graph_steps)
        solver.add_force_term(ConstantForce(model, [free], (0.0, 0.0, 1e-6)))
        state, control = model.state(), model.control()
        solver.step(state, state, control, dt=dt)
        z1 = state.node_pos.numpy()[free, 2]
        assert z1 == pytest.approx(dt * dt * 1e-6 / model.node_mass_np[free], rel=1e-12)
        solver.advance(state, control, dt, 120)
        results.append(state.node_pos.numpy())
    assert np.array_equal(results[0], results[1])  # 2 graphs of 50 + 20 steps == 17 graphs of 7 + 1 step


class ShortListsForce(ConstantForce):
    """A constant force whose host-side lists hold for 13 steps only: the solver must cut every chunk to 13 steps."""

    def __init__(self, model, nodes, force_N, dt):
        super().__init__(model, nodes, force_N)
        self.dt, self.horizons = dt, []

    def prepare(self, state, control, horizon_s):
        self.horizons.append(horizon_s)
        return 13 * self.dt


def test_chunks_cut_short_by_a_term_replay_as_graphs_and_equal_plain_steps(make_strip):
    """A term whose lists hold for 13 steps: advance() cuts each chunk to 13 (replayed as graphs of 8, 4 and 1 steps) and
    gives, bit for bit, what 120 single steps give; prepare is asked again before each chunk."""
    model = make_strip()
    free = int(np.flatnonzero(model.node_dof_locked_np == 0)[0])
    dt = 0.5 * model.stable_time_step()
    p0 = model.film.node_pos_m.copy()
    p0[:, 0] *= 1.02  # loaded bonds
    out = []
    for stepped in (False, True):
        solver = mw.Solver(model, graph_steps=50, damping=0.1)
        term = ShortListsForce(model, [free], (0.0, 0.0, 1e-6), dt)
        solver.add_force_term(term)
        state, control = model.state(), model.control()
        state.node_pos.assign(p0)
        control.set_clamp_velocity(model.clamp_names[-1], (0.1, 0.0, 0.0))
        if stepped:
            for _ in range(120):
                solver.step(state, state, control, dt=dt)
        else:
            solver.advance(state, control, dt, 120)
            assert len(term.horizons) == 10  # ceil(120 / 13) chunks, each prepared
            assert {k[4] for k in solver._graphs} == {8, 4, 2}  # 13 = 8 + 4 + 1 (one step launched directly); the last 3 = 2 + 1
        out.append((state.node_pos.numpy(), state.node_vel.numpy()))
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])


def test_gravity_is_a_force_term_with_exact_free_fall(make_strip):
    """Free nodes under gravity (no bonds loaded, no damping): z_n = -g dt^2 n(n+1)/2; clamps react with the weight."""
    model = make_strip(k=1e-9)
    solver = mw.Solver(model, gravity_m_s2=(0.0, 0.0, -9.81))
    assert [t.name for t in solver.force_terms] == ["bonds", "gravity"]
    state, control = model.state(), model.control()
    weight = solver.measure(state).clamp_force_N
    for name, nodes in model.clamp_nodes.items():
        assert weight[name][2] == pytest.approx(9.81 * model.node_mass_np[nodes].sum(), rel=1e-12)
    dt, n = 1e-5, 40
    for _ in range(n):
        solver.step(state, state, control, dt=dt)
    free = model.node_dof_locked_np == 0
    z = state.node_pos.numpy()[free, 2]
    np.testing.assert_allclose(z, -9.81 * dt * dt * n * (n + 1) / 2, rtol=1e-9)
    assert mw.Solver(model).force_terms[-1].name == "bonds"  # no gravity term unless asked


def test_graph_capture_loads_the_modules_of_the_terms(make_strip):
    solver = mw.Solver(make_strip(), gravity_m_s2=(0, 0, -1.0))
    assert solver.kernel_modules == (kernels.nodes, kernels.bonds)


def test_every_law_is_reachable_through_the_registry():
    """Each registered law's config fields are config keys and CLI flags; --bond-law builds it; Model/State use its arrays."""
    from mulchwarp.config import FilmRunConfig
    from mulchwarp.protocols import tensile

    names = {f.name for f in dataclasses.fields(FilmRunConfig)}
    flags = {f.name for f in flag_fields(tensile.TensileConfig)}
    assert set(mw.BOND_LAWS) >= {"elastic", "elastoplastic", "viscoelastic", "cohesive"}
    for law_name, law in mw.BOND_LAWS.items():
        assert set(law.config_fields) <= names and set(law.config_fields) <= flags, law_name
        cfg = tensile.TensileConfig(width_m=0.004, length_m=0.012, bond_law=law_name, compression=True)
        setup = tensile.build(cfg)
        assert isinstance(setup.model.bond_law, law)
        state = setup.model.state()
        for state_name in state.law_state_names:
            assert getattr(state, state_name).shape[0] == setup.model.bond_count
        setup.solver.advance(state, setup.control, setup.spec.dt_s, 60)  # the kernel runs


def test_no_law_dispatch_outside_the_laws_package():
    """No isinstance test against a law class outside mulchwarp/laws (the registry is the only dispatch)."""
    laws = set(mw.BOND_LAWS[n].__name__ for n in mw.BOND_LAWS)
    offenders = []
    for path in (ROOT / "mulchwarp").rglob("*.py"):
        if "laws" in path.parts:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "isinstance":
                if any(isinstance(n, ast.Name) and n.id in laws for n in ast.walk(node.args[1])):
                    offenders.append(f"{path.name}:{node.lineno}")
    assert not offenders


def _package_imports() -> dict:
    """{module: the mulchwarp modules it imports}, read from the source (imports inside functions too), mulchwarp.kernels
    and the top package's face (``from . import __version__``) left out."""
    files = {p: p.relative_to(ROOT).with_suffix("") for p in (ROOT / "mulchwarp").rglob("*.py") if "kernels" not in p.parts}
    modules = {".".join(r.parts[:-1] if r.name == "__init__" else r.parts): p for p, r in files.items()}
    graph = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)] if node.level else []
                target = ".".join(base + ([node.module] if node.module else []))
                for alias in node.names:  # `from . import partition` names a module; `from .x import y` a name in x
                    found.add(f"{target}.{alias.name}" if f"{target}.{alias.name}" in modules else target)
            elif isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
        graph[name] = {m for m in found if m in modules and m not in (name, "mulchwarp")}
    return graph


def test_the_package_imports_in_no_circle():
    """No two of mulchwarp's modules import each other, directly or round a loop, not even inside a function: each
    stands above what it uses (the solver above its thread steppers, the sweep above the run folders, the soil below
    the cache folder's owner)."""
    graph = _package_imports()
    assert "mulchwarp.model" in graph["mulchwarp.partition"] and "mulchwarp.partition" in graph["mulchwarp.solver"]  # in functions
    assert "mulchwarp.protocols" in graph["mulchwarp.sweep"] and "mulchwarp.errors" in graph["mulchwarp.laws.cohesive"]
    index, low, stack, on, circles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                on.discard(w)
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                circles.append(sorted(part))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not circles, circles


def test_protocols_come_from_the_registry_with_their_flags():
    from mulchwarp.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, protocol in mw.PROTOCOLS.items():
        assert name in sub.choices
        dests = {a.dest for a in sub.choices[name]._actions}
        assert {f.name for f in flag_fields(protocol.config_cls)} <= dests


def test_every_protocol_builds_its_film_through_the_configs_model_builder():
    """FilmRunConfig.model_builder gives a film every modifier of the config (anisotropy, strength scatter): a protocol
    that made its own ModelBuilder for a film could miss one and ignore its inputs (the pickup took --td-*-ratio and
    built an isotropic film). A ModelBuilder made in a protocol has no film (None), as the repose test's."""
    offenders = []
    for path in sorted((ROOT / "mulchwarp" / "protocols").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", None)) == "ModelBuilder":
                first = node.args[0] if node.args else None
                if not (isinstance(first, ast.Constant) and first.value is None):
                    offenders.append(f"{path.name}:{node.lineno}")
    assert not offenders


@pytest.mark.parametrize("name", sorted(mw.PROTOCOLS))
def test_an_input_a_protocol_does_not_read_is_refused_and_not_offered(name, capsys):
    """Each input a protocol declares it does not read (mulchwarp.config.unused_inputs: the pace of a pull the soil's
    speed response rules out, an approach where there is none, a film's where there is no film) is refused at any value
    but its default, naming it and why, is not in --help, and the inputs it reads are (the film protocols' paces)."""
    from mulchwarp.cli import build_parser
    from mulchwarp.config import unused_inputs

    cls = mw.PROTOCOLS[name].config_cls
    unused = unused_inputs(cls)
    want = {"tensile": {"approach_pace"}, "tear": set(), "puncture": {"approach_pace"}, "pullout": {"pace_max", "approach_pace"},
            "pickup": {"pace_max", "approach_pace"}}  # fmt: skip
    if name in want:
        assert set(unused) == want[name]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in {"pace_max", "approach_pace"} & set(unused):  # (the repose test's film keys: each refused in tests/test_repose.py)
        with pytest.raises(mw.InputError, match=rf"^{key}: {unused[key][:20]}"):
            cls(**{key: 2.5})
    for key in {"pace_max", "approach_pace"} - set(unused):
        assert getattr(cls(**{key: 2.5}), key) == 2.5
    sub = next(a for a in build_parser()._actions if a.dest == "command").choices[name]
    text = sub.format_help()
    for key in ("pace_max", "approach_pace"):
        flag = fields[key].metadata["flag"]
        assert (flag in text) == (key not in unused), (name, flag)


def test_generated_config_reference_is_current():
    """docs/config.md is generated from the config fields (tools/config_docs.py); it must match them."""
    import subprocess
    import sys

    p = subprocess.run([sys.executable, str(ROOT / "tools" / "config_docs.py"), "--check"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr


@pytest.mark.parametrize("device", DEVICES)
def test_engine_invariants_on_every_device(make_strip, device):
    """Fixed nodes never move, broken bonds stay broken and give zero force, internal forces sum to zero."""
    model = make_strip(break_force=0.004, device=device)
    solver, state, control = mw.Solver(model, damping=0.2), model.state(), model.control()
    control.set_clamp_velocity("moving", (0.5, 0.0, 0.0))
    dt = 0.9 * solver.stable_dt_s
    broken_before = None
    for _ in range(8):
        solver.advance(state, control, dt, 500)
        broken = state.bond_broken_step.numpy()
        if broken_before is not None:
            assert np.all(broken[broken_before >= 0] == broken_before[broken_before >= 0])
        broken_before = broken
    fixed = model.clamp_nodes["fixed"]
    assert np.array_equal(state.node_pos.numpy()[fixed], model.film.node_pos_m[fixed])
    assert (broken >= 0).any()
    m = solver.measure(state)
    total = solver.last_node_force().sum(axis=0)  # bonds only: pairs cancel
    assert np.abs(total).max() <= 1e-12 * max(1.0, np.abs(m.clamp_force_N["moving"]).max())
    assert m.broken_bonds == int((broken >= 0).sum())
    assert math.isfinite(m.elastic_energy_J)


def test_every_subpackage_is_installed():
    """pyproject's package list names every package folder (a non-editable install would miss the others)."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"mulchwarp." + ".".join(p.parent.relative_to(ROOT / "mulchwarp").parts) if p.parent != ROOT / "mulchwarp" else "mulchwarp"
             for p in (ROOT / "mulchwarp").rglob("__init__.py")}  # fmt: skip
    assert found | {"mulchwarp.kernels"} == listed


def test_every_kernel_a_step_launches_is_in_a_module_loaded_before_capture():
    """On cuda:0 a captured graph cannot load a Warp module or copy to the host, so every kernel a step launches must
    come from ``solver.kernel_modules`` (loaded before the capture), and a step reads no array back. On the CPU both
    would pass quietly; this test is how the CPU suite sees them. The scene has every term: each bond law, gravity, air drag, self-contact, soil,
    a plane, a sphere, an exact box, a mesh with sharp edges (the vertex-facet test) and a capsule."""
    import trimesh

    from mulchwarp.bodies import Motion, box, capsule, mesh_shape, sphere
    from mulchwarp.forces import AirDrag
    from mulchwarp.protocols import tensile
    from mulchwarp.soil import ContactPair, Soil

    launched, host_reads = [], []
    real_launch, real_numpy = wp.launch, wp.array.numpy

    def recording_launch(kernel, *args, **kwargs):
        launched.append(kernel)
        return real_launch(kernel, *args, **kwargs)

    def recording_numpy(self):  # a device-to-host copy inside a capture: an error on cuda:0, a stale value on replay
        host_reads.append(self.shape)
        return real_numpy(self)

    checked = set()
    for law_name in mw.BOND_LAWS:
        cfg = tensile.TensileConfig(width_m=0.006, length_m=0.012, bond_law=law_name, compression=True)
        built = tensile.build(cfg).model
        b = mw.ModelBuilder(built.film, built.material, built.bond_law)
        b.add_ground(-0.002)
        b.add_body("ball", sphere(1e-3, (0.003, 0.003, 0.0015)), Motion(velocity_m_s=(0.0, 0.0, -0.01)))
        b.add_body("block", box((0.002, 0.002, 0.002), (0.003, 0.009, 0.0012)))
        b.add_body("wedge", mesh_shape(trimesh.creation.box((0.002, 0.002, 0.002)).apply_translation((0.0045, 0.006, 0.0012))))
        b.add_body("tine", capsule(5e-4, 0.003, (0.0015, 0.006, 0.001)))
        rng = np.random.default_rng(0)
        pos = np.column_stack([rng.uniform(0, 0.006, 20), rng.uniform(0, 0.012, 20), rng.uniform(0.0016, 0.004, 20)])
        b.add_soil(Soil(pos, 5e-4 * np.ones(20), soil_soil=ContactPair(friction=0.5, rolling_friction=0.1)))
        model = b.finalize("cpu")
        solver = mw.Solver(model, gravity_m_s2=(0.0, 0.0, -9.81), self_contact=True)
        solver.add_force_term(AirDrag(model, 1.2))
        state, control = model.state(), model.control()
        dt = 0.5 * solver.stable_dt_s
        launched.clear()
        wp.launch = recording_launch
        try:
            solver._prepare_chunk(state, control, dt, 1)
            before = len(launched)
            host_reads.clear()
            wp.array.numpy = recording_numpy
            try:
                solver._step(state, state, control, None, dt)  # exactly what a captured graph holds
            finally:
                wp.array.numpy = real_numpy
        finally:
            wp.launch = real_launch
        step_kernels = launched[before:]
        assert step_kernels, law_name
        assert host_reads == [], (law_name, host_reads)
        loaded = {m.__name__ for m in solver.kernel_modules}
        for kernel in step_kernels:
            assert kernel.module.name in loaded, (law_name, kernel.key, kernel.module.name, sorted(loaded))
        checked |= {k.key for k in step_kernels}
    # the scene reached the terms it is meant to check
    assert {"soil_pair_forces", "soil_forces", "body_vertex_facet_contact", "bond_body_contact", "node_body_contact"} <= checked


def test_a_source_tree_imports_its_own_kernels_beside_an_installed_checkout(tmp_path):
    # a copy of the tree (a worktree, an unpacked release) run from its root loads its own kernels/, not those of the
    # checkout installed in the environment (an editable install's finder maps mulchwarp.kernels to that one)
    import shutil
    import subprocess
    import sys

    for name in ("mulchwarp", "kernels"):
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    code = "import mulchwarp, mulchwarp.kernels.soil as s; print(mulchwarp.__file__); print(s.__file__)"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True).stdout.split()
    assert [Path(p).resolve().is_relative_to(tmp_path.resolve()) for p in out] == [True, True], out
