"""One parameter table (models.params.PARAMETERS), one message at every door: a bad value
of each parameter is refused alike by the API (422 at params.<name>), by `drift evaluate`
(exit 2) and by `DriftModel.fit` (ValueError), each with the table's message; the schema
states the table's bounds and defaults."""

from __future__ import annotations

import pytest

from models.drift import DriftModel
from models.params import PARAMETERS, Parameter
from service.cli import main as cli
from tests.service.helpers import ADMIN, seed_device, sim_runs

#: The parameters `drift evaluate` takes, by flag.
CLI_FLAGS = {
    "method": "--method",
    "level": "--level",
    "alpha": "--alpha",
    "wavelet": "--wavelet",
    "sigma": "--sigma",
    "anchor_s": "--anchor-s",
}


def bad_values(row: Parameter) -> list:
    """Values the row refuses, from the row itself: past each bound, a bool, a string not
    among its choices, a number where it takes a choice."""
    if row.subset:
        return [[], ["t", "t"], ["speed"], "t"]
    if row.choices:
        return ["no-such-choice", 3]
    out: list = [True, "many"]
    if row.low is not None:
        out.append(row.low if row.low_open else row.low - 1)
    if row.high is not None:
        out.append(row.high + 1)
    if row.number is int:
        out.append(row.low + 0.5)
    return out


CASES = [
    pytest.param(name, value, id=f"{name}={value!r}")
    for name, row in PARAMETERS.items()
    for value in bad_values(row)
]


def _message(name: str, value) -> str:
    with pytest.raises(ValueError) as err:
        DriftModel(**{name: value}).fit(sim_runs(2, n_samples=128))
    return str(err.value)


@pytest.mark.parametrize("name, value", CASES)
def test_the_api_and_the_python_api_refuse_alike(client, row_counts, name, value):
    seed_device(client, "P-1", n_runs=2)
    before = row_counts()
    r = client.post("/v1/devices/P-1/models", json={"params": {name: value}}, headers=ADMIN)
    assert r.status_code == 422, r.text
    errors = [e for e in r.json()["errors"] if e["loc"][:3] == ["body", "params", name]]
    assert errors, r.json()
    assert errors[0]["msg"] == _message(name, value)
    assert row_counts() == before


def cli_values(name: str) -> list:
    """The row's bad values as a command line carries them: words for a choice; for a flag
    argparse reads as a number, the numbers of its type (argparse refuses the rest itself)."""
    row = PARAMETERS[name]
    if row.choices:
        return [str(v) for v in bad_values(row)]
    values = [v for v in bad_values(row) if not isinstance(v, bool | str)]
    if row.number is int:
        values = [v for v in values if float(v).is_integer()]
    return values + (["many"] if name == "sigma" else [])


@pytest.mark.parametrize(
    "name, value",
    [
        pytest.param(name, value, id=f"{name}={value!r}")
        for name in CLI_FLAGS
        for value in cli_values(name)
    ],
)
def test_drift_evaluate_refuses_alike(capsys, name, value):
    """Every bad value the command line can carry gets the table's message and exit 2,
    before any run is read."""
    argv = ["evaluate", "--simulate", CLI_FLAGS[name], str(value)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert _message(name, value) in err, err


def test_the_schema_states_the_table():
    from service.schemas.versions import TrainingParams

    schema = TrainingParams.model_json_schema()["properties"]
    for name, row in PARAMETERS.items():
        field = schema[name]
        assert field.get("default") == row.default, name
        assert field.get("description") == row.description, name
        flat = {k: v for option in [field, *field.get("anyOf", [])] for k, v in option.items()}
        for key, bound in row.schema().items():
            assert flat.get(key) == bound, (name, key)
