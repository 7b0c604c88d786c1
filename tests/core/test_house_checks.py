"""The house rules as checks: the import layers (tools/check_layers.py) and the function
length limit (tools/check_functions.py), on the real tree and on planted offences."""
import importlib.util
import pathlib
import textwrap

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _tool(name):
    spec = importlib.util.spec_from_file_location(f"sf_{name}", ROOT / "tools" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


layers = _tool("check_layers")
functions = _tool("check_functions")


def test_fusion_imports_run_down_the_layers_without_circles():
    assert layers.check() == []
    assert layers.absolute_imports() == []


def test_every_fusion_module_has_a_layer():
    for mod in layers.graph():
        layers.layer_of(mod)          # raises SystemExit for a module in no layer


def test_a_back_arrow_a_circle_and_blender_are_caught():
    g = layers.graph()
    g["fusion.errors"] = dict(g["fusion.errors"], **{"fusion.engine.core": 3})
    g["fusion.engine.faces"] = dict(g["fusion.engine.faces"], **{"fusion.engine.front": 5})
    g["fusion.readers.ntu"] = dict(g["fusion.readers.ntu"], **{"bpy": 7})
    problems = layers.check(g)
    assert any("fusion/errors:3" in p and "runs back up" in p for p in problems)
    assert any(p.startswith("import circle") and "fusion.engine.faces" in p
               and "fusion.engine.front" in p for p in problems)
    assert any("fusion/readers/ntu:7" in p and "bpy" in p for p in problems)


def test_no_function_over_the_limit_without_a_reason():
    bad = [f for f in functions.long_functions() if not f[3]]
    assert bad == [], "\n".join(f"{w}: {n} is {k} lines" for w, n, k, _ in bad)


def test_a_long_function_is_caught_unless_its_docstring_says_why(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(functions.MAX_LINES))
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "m.py").write_text(textwrap.dedent('''
        def short():
            return 1


        def long_one():
            """No reason here."""
        ''') + body + textwrap.dedent('''


        class K:
            def long_method(self):
                """A method.

                Why long: a planted example.
                """
        ''') + body.replace("    ", "        ") + "\n")
    found = functions.long_functions(("pkg",), tmp_path)
    assert [(n, ok) for _, n, _, ok in found] == [("long_one", False), ("K.long_method", True)]
