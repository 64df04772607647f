from pathlib import Path

from common.machine import cpu_model, machine_info


def test_cpu_model_reads_the_first_model_name(tmp_path: Path) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 7B13\n\n"
                    "processor\t: 1\nmodel name\t: other\n")
    assert cpu_model(info) == "AMD EPYC 7B13"


def test_cpu_model_falls_back_without_a_model_name(tmp_path: Path) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t:   \n")
    assert cpu_model(info) not in ("", "AMD EPYC 7B13")
    assert isinstance(cpu_model(tmp_path / "missing"), str) and cpu_model(tmp_path / "missing")


def test_machine_info_is_plain_json_values() -> None:
    import json

    info = machine_info()
    assert set(info) == {"cpu_model", "cpus", "python", "platform"}
    assert json.loads(json.dumps(info)) == info
