"""`innon.datasets` exports the pipeline API lazily: importing the package stays light."""

from __future__ import annotations

import subprocess
import sys


def test_package_import_is_light_and_exports_resolve():
    code = (
        "import sys, innon.datasets as d\n"
        "heavy = [m for m in ('torch', 'av', 'pyarrow') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "from innon.datasets import MixtureDataset, LoaderConfig, MixtureRecipe, get_recipe, Normalizer, RunningStats\n"
        "from innon.datasets import loader, mixture, normalize, stats\n"
        "assert MixtureDataset is loader.MixtureDataset and LoaderConfig is loader.LoaderConfig\n"
        "assert MixtureRecipe is mixture.MixtureRecipe and get_recipe is mixture.get_recipe\n"
        "assert Normalizer is normalize.Normalizer and RunningStats is stats.RunningStats\n"
        "names = {'MixtureDataset', 'LoaderConfig', 'LoaderError', 'MixtureRecipe', 'MixtureSource',\n"
        "         'MixtureSampler', 'get_recipe', 'Normalizer', 'RunningStats'}\n"
        "assert set(d.__all__) == names and names <= set(dir(d))\n"
        "try:\n    d.NoSuchThing\nexcept AttributeError:\n    pass\nelse:\n    raise SystemExit('no error')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
