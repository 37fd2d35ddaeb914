"""The kind sections of the run config as tagged unions (issue 16): each
kind's model has only its own fields, a field of another kind is refused by
name, a later layer that changes a kind drops the earlier layers' fields of
the kind it replaces, configs stored before the unions still load, the
JSON schema says which field belongs to which kind, and every kind has its
builder."""
from __future__ import annotations

import json
import typing
from pathlib import Path

import pytest
from pydantic import TypeAdapter, ValidationError

from engine import compensator, rigs, substructure
from engine.campaign.spec import parse_spec, plan
from engine.config import (
    KIND_SECTIONS,
    CompensatorConfig,
    ConfigError,
    ExcitationConfig,
    RigConfig,
    RunConfig,
    SubstructureConfig,
    owners,
    stored_config,
)
from engine.presets import PRESETS, build_config
from engine.rigs.simulated import KIND_CODES
from engine.signals import factory
from server.errors import refusal

# model_dump(mode="json") of configs made by main 252d244, before the unions:
# every section holds every kind's fields (what recordings and campaign stores hold)
FLAT = json.loads((Path(__file__).parent / "data" / "flat_configs.json").read_text())

# the fields a kind needs to be valid at all (identified: a model; mdof: matrices)
REQUIRED = {
    ("rig", "identified"): {"model": {"num": [1.0], "den": [0.02, 1.0]}},
    ("substructure", "mdof"): {"mass": [[1.0]], "damping": [[0.1]], "stiffness": [[100.0]]},
}


def kinds():
    for section, base in KIND_SECTIONS.items():
        for kind in base.KINDS:
            yield section, base, kind


def foreign_fields():
    """(section, kind, a field another kind of the section has and this one has not)."""
    for section, base, kind in kinds():
        own = base.KINDS[kind].model_fields
        for other in base.KINDS.values():
            for name in other.model_fields:
                if name not in own:
                    yield section, kind, name


def default(base, name):
    model = base.KINDS[owners(base, name)[0]]
    return model.model_fields[name].get_default(call_default_factory=True)


@pytest.mark.parametrize("section, base, kind", list(kinds()), ids=lambda x: x if isinstance(x, str) else "")
def test_every_kind_accepts_each_of_its_own_fields_given(section, base, kind):
    model = base.KINDS[kind]
    # every field given, each at its default (as JSON: what a file or a body holds)
    given = model(**REQUIRED.get((section, kind), {})).model_dump(mode="json")
    assert set(given) == set(model.model_fields)
    value = TypeAdapter(base.UNION).validate_python(given)
    assert type(value) is model and value.kind == kind
    assert set(value.model_dump()) == set(model.model_fields)   # a dump holds only its kind's fields


@pytest.mark.parametrize("section, kind, name", sorted(set(foreign_fields())))
def test_a_field_of_another_kind_is_refused_by_name(section, kind, name):
    base = KIND_SECTIONS[section]
    tree = {section: {"kind": kind, name: default(base, name), **REQUIRED.get((section, kind), {})}}
    with pytest.raises(ConfigError) as err:
        build_config(None, tree)
    entry = next(e for e in err.value.errors if e["key"] == f"{section}.{name}")
    have = owners(base, name)
    assert entry["message"].startswith(f"{section}.{name} is ")
    assert f"{' or '.join(have)} field; this {section} is {kind}" in entry["message"]


def test_the_issue_example_names_the_kind_and_the_fix():
    with pytest.raises(ConfigError) as err:
        build_config(None, sets=["rig.kp=400"])
    assert err.value.key == "rig.kp" and err.value.value == 400
    assert err.value.errors[0]["message"] == ("rig.kp is a servo-hydraulic field; this rig is first-order: "
                                              "set rig.kind = servo-hydraulic, or remove rig.kp")


def test_a_kind_that_is_none_of_the_sections_is_refused_with_the_choices():
    with pytest.raises(ConfigError) as err:
        build_config("sim3", sets=["compensator.kind=lead"])
    assert err.value.key == "compensator.kind" and err.value.value == "lead"
    assert "allowed: 'eadc', 'none', 'model-based', 'polynomial', 'ats', 'coupled' or 'rls-fir'" in err.value.errors[0]["message"]


def test_a_section_without_kind_is_its_default_kind():
    cfg = build_config(None, {"rig": {"tau": 0.03}, "compensator": {"alpha": 20.0}, "excitation": {"amplitude": 0.02}})
    assert (cfg.rig.kind, cfg.compensator.kind, cfg.excitation.kind, cfg.substructure.kind) == \
        ("first-order", "eadc", "sine", "none")
    assert RigConfig().kind == "first-order" and type(RigConfig(kind="benchmark")).__name__ == "BenchmarkRig"


# ---- layers ------------------------------------------------------------------

@pytest.mark.parametrize("preset, sets, section, dropped", [
    ("case1", ["rig.kind=benchmark"], "rig", "kp"),
    ("test-a", ["rig.kind=first-order"], "rig", "specimen"),
    ("sim3", ["compensator.kind=none"], "compensator", "alpha"),
    ("sim1", ["excitation.kind=sine"], "excitation", "rms"),
    ("case1", ["substructure.kind=opensees"], "substructure", "isolated_period"),
])
def test_a_later_layer_that_changes_a_kind_drops_the_earlier_fields_of_the_old_kind(preset, sets, section, dropped):
    assert dropped in PRESETS[preset][section]
    cfg = build_config(preset, sets=sets)
    assert dropped not in getattr(cfg, section).model_dump()
    # the shared fields of the earlier layer stay (the preset's noise on y)
    if section == "rig":
        assert cfg.rig.model_dump().get("noise_rms") == PRESETS[preset]["rig"]["noise_rms"]


def test_a_file_or_body_layer_changes_a_kind_as_a_set_does():
    assert build_config("case1", {"rig": {"kind": "benchmark"}}) == build_config("case1", sets=["rig.kind=benchmark"])


def test_fields_given_with_the_kind_or_after_it_are_checked_strictly():
    with pytest.raises(ConfigError, match="compensator.alpha is an eadc or model-based or coupled field"):
        build_config("sim3", sets=["compensator.kind=none", "compensator.alpha=20"])
    with pytest.raises(ConfigError, match="compensator.alpha is an eadc or model-based or coupled field"):
        build_config("sim3", {"compensator": {"kind": "none", "alpha": 20.0}})
    # given in a layer before the one that changes the kind: the replaced kind's, dropped
    assert build_config("sim3", sets=["compensator.alpha=20", "compensator.kind=none"]).compensator.kind == "none"


def test_a_campaign_axis_over_the_kind_drops_the_bases_fields_of_the_replaced_kind():
    spec = parse_spec({"preset": "sim3", "set": {"compensator.alpha": 20.0, "duration": 1.0},
                       "grid": {"compensator.kind": ["eadc", "none", "polynomial"]}})
    samples = plan(spec)
    comp = [s.config["compensator"] for s in samples]
    assert [c["kind"] for c in comp] == ["eadc", "none", "polynomial"]
    assert comp[0]["alpha"] == 20.0 and "alpha" not in comp[1] and "alpha" not in comp[2]


# ---- configs stored before the unions ------------------------------------------

@pytest.mark.parametrize("name", sorted(FLAT))
def test_a_flat_config_stored_before_the_unions_loads(name):
    flat = FLAT[name]
    assert "kp" in flat["rig"] and "rms" in flat["excitation"]   # every kind's fields
    with pytest.raises(ValidationError):
        RunConfig.model_validate(flat)   # which a strict validation refuses
    cfg = stored_config(flat)
    if name in PRESETS:
        assert cfg == build_config(name)
    for section, base in KIND_SECTIONS.items():
        kept = getattr(cfg, section).model_dump(mode="json")
        model = base.KINDS[kept["kind"]]
        assert {k: v for k, v in kept.items() if k in flat[section]} == \
            {k: v for k, v in flat[section].items() if k in model.model_fields}
        newer = {k: v for k, v in kept.items() if k not in flat[section]}   # fields added since: their defaults
        assert newer == {k: model.model_fields[k].default for k in newer}


# ---- the schema ------------------------------------------------------------------

def test_the_schema_maps_each_kind_to_a_model_with_only_its_fields():
    schema = RunConfig.model_json_schema()
    for section, base in KIND_SECTIONS.items():
        union = schema["properties"][section]
        assert union["discriminator"]["propertyName"] == "kind"
        mapping = union["discriminator"]["mapping"]
        assert set(mapping) == set(base.KINDS)
        assert [ref["$ref"] for ref in union["oneOf"]] == [mapping[k] for k in base.KINDS]
        for kind, ref in mapping.items():
            props = schema["$defs"][ref.split("/")[-1]]["properties"]
            assert props["kind"]["const"] == kind
            assert set(props) == set(base.KINDS[kind].model_fields)
    rig = {k: schema["$defs"][ref.split("/")[-1]]["properties"]
           for k, ref in schema["properties"]["rig"]["discriminator"]["mapping"].items()}
    assert "kp" in rig["servo-hydraulic"] and "kp" not in rig["first-order"] and "tau" in rig["first-order"]


# ---- registries -------------------------------------------------------------------

def test_every_literal_kind_has_its_model_and_its_builder():
    for base in (RigConfig, CompensatorConfig, ExcitationConfig, SubstructureConfig):
        assert tuple(base.KINDS) == typing.get_args(base.model_fields["kind"].annotation)
    assert set(RigConfig.KINDS) == set(rigs._BUILDERS) | set(KIND_CODES)
    assert set(rigs._DESCRIBE) == set(KIND_CODES)
    assert set(CompensatorConfig.KINDS) == set(compensator.KINDS) | set(compensator.SEVERAL_ACTUATORS)
    assert set(ExcitationConfig.KINDS) == set(factory._BUILDERS)
    assert set(SubstructureConfig.KINDS) == set(substructure._STRUCTURES)


# ---- ConfigError's fields ------------------------------------------------------------

def test_config_error_carries_key_value_and_rule_and_the_422_reads_them():
    with pytest.raises(ConfigError) as err:
        build_config("sim3", sets=["rig.tau=99"])
    e = err.value
    assert (e.key, e.value) == ("rig.tau", 99) and "0 < rig.tau <= 10" in e.rule
    assert e.errors == [{"key": "rig.tau", "value": 99, "message": e.rule}]
    # a refusal found while building a run: its fields, whatever its text says first
    cfg = build_config("test-a")
    built = ConfigError("dt = 1 makes this unstable", key="rig.kp", value=123.0)
    assert refusal(built, cfg) == [{"key": "rig.kp", "value": 123.0, "message": "dt = 1 makes this unstable"}]
    assert refusal(ValueError("rig.kp = 5 is bad"), cfg)[0]["key"] == "(config)"


def test_a_recording_written_with_a_flat_config_reads_back_in_the_new_shape(tmp_path):
    """A file whose metadata holds an old flat config (every kind's fields):
    the reader gives the kind's fields only, the same shape as a new file's,
    and the stored-config reader makes the RunConfig the run had."""
    from engine.recording import RecordingWriter
    from engine.recording import open as open_recording
    from engine.recording.reader import summary

    flat = FLAT["sim3+ats"]
    path = tmp_path / "old.mcap"
    writer = RecordingWriter(path, run_id="old", config=flat, info={}, substructure=False, timing=False)
    writer.close("completed")
    for config in (open_recording(path).config, summary(path)["config"]):
        assert config["compensator"]["kind"] == "ats" and "alpha" not in config["compensator"]
        assert "kp" not in config["rig"] and config["rig"]["tau"] == flat["rig"]["tau"]
        assert stored_config(config) == build_config("sim3", sets=["compensator.kind=ats"])
