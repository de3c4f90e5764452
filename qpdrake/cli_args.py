"""What every qpdrake command that flies a scenario takes: its scenario arguments, and the
scenario they name (cli.py and cli_logs.py share them)."""


def scenario_arguments(p):
    """--scenario_file, --scenario_name and --scenario_text on parser ``p``."""
    p.add_argument("--scenario_file", default=None,
                   help="scenario YAML (default: the packaged paper.yaml, diagrams/paper.yaml "
                   "in the repository)")
    p.add_argument("--scenario_name", default=None, help="which named scenario in the file")
    p.add_argument("--scenario_text", default=None,
                   help="YAML applied on top, e.g. '{leader: {damping: [1, 1, 1]}}'")


def load(args):
    """The Scenario the parsed ``args`` name (ScenarioError says what is wrong)."""
    from .scenario import DEFAULT_SCENARIO_FILE, load_scenario
    file = args.scenario_file or DEFAULT_SCENARIO_FILE
    return load_scenario(file, args.scenario_name, args.scenario_text)
