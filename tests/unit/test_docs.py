"""The README documents every scenario key and the commands it promises."""

import re
from pathlib import Path

from pydantic import BaseModel

from scenarios.schema import Scenario

README = Path(__file__).resolve().parents[2] / "README.md"


def leaf_keys(model: type[BaseModel], prefix: str = "") -> list[str]:
    keys = []
    for field_name, field in model.model_fields.items():
        name = field.alias or field_name  # the key as written in TOML
        annotation = field.annotation
        inner = getattr(annotation, "__args__", ())
        nested = annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None
        items = [a for a in inner if isinstance(a, type) and issubclass(a, BaseModel)]
        if nested is not None:
            keys += leaf_keys(nested, f"{prefix}{name}.")
        elif items:
            keys += leaf_keys(items[0], f"{prefix}{name}.")
        else:
            keys.append(f"{prefix}{name}")
    return keys


def test_every_scenario_key_is_in_the_readme_reference():
    text = README.read_text()
    section = text[text.index("## Scenario reference") : text.index("## The run directory")]
    documented = set(re.findall(r"`([^`]+)`", section))
    words = {w.strip(" []") for item in documented for w in re.split(r"[ ,.]+", item)}
    missing = [key for key in leaf_keys(Scenario) if key.split(".")[-1] not in words and key not in documented]
    assert not missing, f"scenario keys missing from the README's scenario reference: {missing}"


def test_readme_starts_with_the_two_commands():
    head = README.read_text().splitlines()[:12]
    assert any("sff run" in line for line in head)
    assert any("pytest" in line for line in head)
