"""Short runs just work: ``activegran run --strain S`` with S not above the default transient."""

import pytest

from activegran import cli, config, io
from activegran.config import SHORT_RUN_TRANSIENT_FRACTION, ConfigError, RunSection, load_run

DEFAULT = RunSection.transient_strain


def test_the_transient_becomes_a_fraction_of_a_short_strain():
    assert SHORT_RUN_TRANSIENT_FRACTION == 0.25 and DEFAULT == 5.0
    for strain in (0.4, 2, DEFAULT):
        cfg, note = load_run(None, [f"run.strain={strain}"])
        assert cfg.run.transient_strain == pytest.approx(0.25 * strain)
        assert note and f"run.strain = {strain:g}" in note and "--transient" in note
    with pytest.raises(ConfigError, match="must be below run.strain"):   # plain load: unchanged
        config.load(None, ["run.strain=2"])


def test_a_transient_that_is_given_or_a_long_strain_is_left_alone(tmp_path):
    cfg, note = load_run(None, ["run.strain=5.5"])                     # above the default
    assert cfg.run.transient_strain == DEFAULT and note is None
    cfg, note = load_run(None, ["run.strain=2", "run.transient_strain=1"])
    assert cfg.run.transient_strain == 1 and note is None
    cfg, note = load_run(None, ["run.strain=2", "run.transient_strain=0"])
    assert cfg.run.transient_strain == 0 and note is None
    with pytest.raises(ConfigError, match="run.transient_strain = 3.0 must be below run.strain = 2.0"):
        load_run(None, ["run.strain=2", "run.transient_strain=3"])    # asked for: an error
    f = tmp_path / "c.toml"
    f.write_text("[run]\nstrain = 3\n")                                  # strain from a file
    cfg, note = load_run(f, [])
    assert cfg.run.transient_strain == 0.75 and note
    f.write_text("[run]\nstrain = 3\ntransient_strain = 4\n")
    with pytest.raises(ConfigError, match="must be below"):
        load_run(f, [])
    cfg, note = load_run(None, [])                                        # defaults: untouched
    assert cfg.run.transient_strain == DEFAULT and cfg.run.strain == 20 and note is None
    with pytest.raises(ConfigError, match="run.strain = -1"):             # bad strain: its own error
        load_run(None, ["run.strain=-1"])


@pytest.mark.slow
def test_activegran_run_with_a_short_strain_finishes_and_says_so(tmp_path, capsys):
    out = tmp_path / "short.h5"
    argv = ["run", "-N", "40", "--strain", "0.4", "-q", "--checkpoint-every", "-1",
            "--set", "preparation.duration=2", "-o", str(out)]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "note: run.strain = 0.4 is not above the default transient (5)" in text
    assert "the first 0.1 (1/4 of the strain) is discarded" in text
    summary = io.read_summary(out)
    assert summary["strain_averaged"] == pytest.approx(0.3, abs=0.03)
    assert "transient_strain = 0.1" in io.read_config_text(out)
    assert cli.main([*argv[:-1], str(tmp_path / "long.h5"), "--transient", "0.2"]) == 0
    assert "note:" not in capsys.readouterr().out
    assert io.read_summary(tmp_path / "long.h5")["strain_averaged"] == pytest.approx(0.2, abs=0.03)
