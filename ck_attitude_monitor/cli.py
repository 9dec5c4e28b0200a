"""
Command-line entry points: ``ck-attitude <command>`` and ``python -m ck_attitude_monitor``.

Each command is ``main(argv) -> int``: 0 success, 1 a failure of the input data, 2 bad arguments.
"""

import argparse
import json
import math
import sys
from typing import Optional, Sequence

from .core.conventions import RAD_TO_DEG
from .core.errors import ParameterError
from .core.noise_models import AngleReadoutNoise, Formula, WhiteRateNoise
from .core.predict import predict, REPORT_PROBABILITIES


def _add_predict(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('predict', help='predict <phi^2> and bounds from datasheet noise values',
                       description='Predict the attitude-error moments (Krobka & Sviridov, 1982) '
                                   'for a noise model over a duration at a constant rate.')
    p.add_argument('--noise-model', choices=('rate_white', 'angle_white'),
                   help='default: angle_white if --angle-noise-stddev is given, else rate_white')
    g = p.add_mutually_exclusive_group()
    g.add_argument('--gyro-noise-density', type=float, metavar='N',
                   help='rate noise density N, rad/s/sqrt(Hz) (Kalibr); K = N^2')
    g.add_argument('--arw', type=float, metavar='ARW', help='angle random walk, deg/sqrt(h)')
    p.add_argument('--angle-noise-stddev', type=float, metavar='SIGMA',
                   help='per-reading angle noise sigma_n, rad (angle_white); K = sigma_n^2 / T')
    p.add_argument('--differentiation-time', type=float, metavar='T',
                   help='differentiation time / reading period T, s (angle_white)')
    p.add_argument('--duration', type=float, required=True, metavar='S', help='duration, s')
    p.add_argument('--rate', type=float, default=0.0, metavar='RAD_S',
                   help='constant rotation rate, rad/s (default 0)')
    p.add_argument('--formula', choices=('verified', 'paper'), default='verified',
                   help='model (2.2): verified forms (default) or (3.7b)/(4.4) as printed')
    p.add_argument('--order', type=int, choices=(2, 4), default=4, help='series order')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(func=_run_predict)


def _model_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser):
    model = args.noise_model or ('angle_white' if args.angle_noise_stddev is not None
                                 else 'rate_white')
    if model == 'rate_white':
        if args.angle_noise_stddev is not None or args.differentiation_time is not None:
            parser.error('argument --angle-noise-stddev/--differentiation-time: '
                         'only for --noise-model angle_white')
        if args.arw is not None:
            return _checked(parser, '--arw', WhiteRateNoise.from_arw, args.arw)
        if args.gyro_noise_density is None:
            parser.error('argument --gyro-noise-density: required for rate_white '
                         '(or give --arw)')
        return _checked(parser, '--gyro-noise-density', WhiteRateNoise.from_noise_density,
                        args.gyro_noise_density)
    if args.gyro_noise_density is not None or args.arw is not None:
        parser.error('argument --gyro-noise-density/--arw: only for --noise-model rate_white')
    for name, value in (('--angle-noise-stddev', args.angle_noise_stddev),
                        ('--differentiation-time', args.differentiation_time)):
        if value is None:
            parser.error(f'argument {name}: required for angle_white')
    return _checked(parser, '--angle-noise-stddev/--differentiation-time',
                    AngleReadoutNoise.from_readout, args.angle_noise_stddev,
                    args.differentiation_time)


def _checked(parser: argparse.ArgumentParser, name: str, factory, *values):
    try:
        return factory(*values)
    except ParameterError as exc:
        parser.error(f'argument {name}: {exc}')


def _run_predict(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    model = _model_from_args(args, parser)
    if not (math.isfinite(args.duration) and args.duration >= 0):
        parser.error(f'argument --duration: must be finite and >= 0, got {args.duration!r}')
    if not math.isfinite(args.rate):
        parser.error(f'argument --rate: must be finite, got {args.rate!r}')
    result = predict(model, args.duration, args.rate, Formula(args.formula), args.order)
    if args.json:
        print(json.dumps(result))
    else:
        print(_predict_table(result))
    return 0


def _predict_table(r: dict) -> str:
    lines = [f"noise model {r['noise_model']}, formula {r['formula']}, order {r['order']}: "
             f"K = {r['K']:.6g} rad^2/s, T = {r['T']:.6g} s, t = {r['duration_s']:.6g} s, "
             f"rate = {r['rate']:.6g} rad/s",
             f"  M2             {r['m2']:.6g} rad^2",
             f"  M4             {r['m4']:.6g} rad^2",
             f"  <phi^2>        {r['phi2']:.6g} rad^2",
             f"  RMS            {math.sqrt(max(r['phi2'], 0.0)) * RAD_TO_DEG:.6g} deg"]
    if r['phi2_exact'] is not None:
        lines.append(f"  <phi^2> exact  {r['phi2_exact']:.6g} rad^2   "
                     f"<psi^2> exact {r['psi2_exact']:.6g} rad^2")
    quantiles = r['quantiles_psi'] or r.get('quantiles_psi_maxwell')
    law = 'exact law' if r['quantiles_psi'] else 'Maxwell approximation'
    cells = ', '.join(f'{float(p) * 100:g} % {quantiles[str(p)] * RAD_TO_DEG:.4g}'
                      for p in REPORT_PROBABILITIES)
    lines.append(f'  psi bounds     {cells} deg ({law})')
    lines.append(f"  series valid   {'yes' if r['series_valid'] else 'NO'} ({r['validity']})")
    return '\n'.join(lines)


def build_parser() -> argparse.ArgumentParser:
    """Build the ``ck-attitude`` parser with all subcommands."""
    parser = argparse.ArgumentParser(prog='ck-attitude',
                                     description=__doc__.strip().split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    _add_predict(sub)
    for extra in _EXTRA_COMMANDS:
        extra(sub)
    return parser


_NODE_OPTIONS = (  # (option, parameter, type) shared by analyze and the node's parameters
    ('--noise-model', 'noise_model', str), ('--gyro-noise-density', 'gyro_noise_density', float),
    ('--angle-noise-stddev', 'angle_noise_stddev', float),
    ('--differentiation-time', 'differentiation_time', float), ('--formula', 'formula', str),
    ('--order', 'order', int), ('--bound-probability', 'bound_probability', float),
    ('--max-gap', 'max_gap', float), ('--max-rate', 'max_rate', float),
    ('--backward-jump-reset', 'backward_jump_reset', float),
    ('--gap-policy', 'gap_policy', str), ('--publish-every-n', 'publish_every_n', int),
    ('--diagnostics-period', 'diagnostics_period', float),
    ('--warn-bound-deg', 'warn_bound_deg', float), ('--error-bound-deg', 'error_bound_deg', float),
)


def _add_analyze(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('analyze', help='run the estimator over MCAP bags',
                       description="Run the node's estimator over rosbag2/MCAP bags.")
    p.add_argument('bags', nargs='+', metavar='BAG', help='rosbag2 directory or .mcap file')
    p.add_argument('--topic', default='/imu/data_raw', help='sensor_msgs/Imu topic')
    p.add_argument('--truth-topic', help='geometry_msgs/QuaternionStamped ground truth')
    p.add_argument('--params-file', help="the node's YAML parameter file")
    for option, name, kind in _NODE_OPTIONS:
        p.add_argument(option, dest=name, type=kind, help=f'node parameter {name}')
    p.add_argument('--out', help="write the node's output topics to this .mcap (or bag dir)")
    p.add_argument('--csv', help='write per-sample results to this CSV file')
    p.add_argument('--plot', help='write a PNG of the predicted RMS and bound over time')
    p.add_argument('--json', action='store_true', help='one JSON object per bag on stdout')
    p.set_defaults(func=_run_analyze)


def _node_values(args: argparse.Namespace, parser: argparse.ArgumentParser) -> dict:
    from . import params
    values = params.defaults()
    if args.params_file:
        values.update(_read_params_file(args.params_file, parser))
    for _, name, _ in _NODE_OPTIONS:
        if getattr(args, name) is not None:
            values[name] = getattr(args, name)
    problem = params.validate(values)
    if problem:
        parser.error(f'invalid parameter: {problem}')
    return values


def _read_params_file(path: str, parser: argparse.ArgumentParser) -> dict:
    import yaml
    from . import params
    try:
        data = yaml.safe_load(open(path)) or {}
    except (OSError, yaml.YAMLError) as exc:
        parser.error(f'argument --params-file: cannot read {path}: {exc}')
    found = {}
    for key in ('/**', 'attitude_monitor', '/attitude_monitor'):
        section = data.get(key, {}) if isinstance(data, dict) else {}
        if isinstance(section, dict):
            found.update(section.get('ros__parameters', {}) or {})
    unknown = sorted(k for k in found if k not in params.BY_NAME and
                     not k.startswith(('qos_overrides', 'use_sim_time')))
    if unknown:
        parser.error(f'argument --params-file: unknown parameters {unknown}')
    return {k: v for k, v in found.items() if k in params.BY_NAME}


def _output_path(base: Optional[str], bag: str, many: bool):
    from pathlib import Path
    if base is None:
        return None
    path = Path(base)
    if many:
        path = path.with_name(f'{path.stem}_{Path(bag).name.replace(".mcap", "")}{path.suffix}')
    return path


def _run_analyze(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from . import params
    from .core.errors import BagError
    from .offline import AnalysisOptions, analyze
    values = _node_values(args, parser)
    try:
        config = params.estimator_config(values)
    except ParameterError as exc:
        parser.error(f'invalid parameter: {exc}')
    code = 0
    many = len(args.bags) > 1
    for bag in args.bags:
        opts = AnalysisOptions(args.topic, args.truth_topic, _output_path(args.out, bag, many),
                               _output_path(args.csv, bag, many),
                               _output_path(args.plot, bag, many), values, progress=True)
        try:
            summary = analyze(bag, config, opts)
        except BagError as exc:
            print(f'ck-attitude analyze: {exc}', file=sys.stderr)
            code = 1
            continue
        if summary.get('truncated'):
            print(f"ck-attitude analyze: {bag}: truncated ({summary['damage']}); analysed "
                  f"the {summary['messages_read']} messages before the damage", file=sys.stderr)
            code = 1
        print(json.dumps(summary) if args.json else _analysis_line(summary))
    return code


def _analysis_line(s: dict) -> str:
    text = (f"{s['bag']}: {s['samples']} samples over {s['duration_s']:.6g} s, "
            f"<phi^2> = {s['phi2']:.6g} rad^2, bound {s['bound_deg']:.4g} deg "
            f"(p = {s['bound_probability']}), series {'valid' if s['series_valid'] else 'INVALID'}"
            f", rejected {sum(s['rejected'].values())}")
    if s.get('psi_realized_deg') is not None:
        text += f", realised error {s['psi_realized_deg']:.4g} deg"
    return text


def _add_make_bags(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser('make-bags', help='write the seeded synthetic bags with ground truth')
    p.add_argument('directory', help='output directory (bags are written inside)')
    p.add_argument('--scenario', action='append', help='only these scenarios (repeatable)')
    p.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default='zstd')
    p.add_argument('--list', action='store_true', help='list the scenarios and exit')
    p.set_defaults(func=_run_make_bags)


def _run_make_bags(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from .core.errors import BagError
    from .scenarios import make_bags, SCENARIOS
    if args.list:
        for name, s in SCENARIOS.items():
            print(f'{name}: {s.motion} motion, {s.sensor} sensor, {s.rate_hz:g} Hz, '
                  f'{s.duration:g} s, seed {s.seed}')
        return 0
    unknown = [n for n in args.scenario or () if n not in SCENARIOS]
    if unknown:
        parser.error(f'argument --scenario: unknown {unknown}; known: {list(SCENARIOS)}')
    try:
        for path in make_bags(args.directory, args.scenario, args.compression):
            print(path)
    except BagError as exc:
        print(f'ck-attitude make-bags: {exc}', file=sys.stderr)
        return 1
    return 0


def _add_replay(sub: argparse._SubParsersAction) -> None:
    from .ros.player import add_arguments
    p = sub.add_parser('replay', help='publish a bag over DDS with its recorded timing',
                       description='Play a rosbag2/MCAP bag over DDS (like ros2 bag play).')
    add_arguments(p)
    p.set_defaults(func=_run_replay)


def _run_replay(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from .ros.player import run
    return run(args, parser)


def _add_demo(sub: argparse._SubParsersAction) -> None:
    from .demo import add_arguments, run
    p = sub.add_parser('demo', help='start the node, replay a bag into it, print the bound')
    add_arguments(p)
    p.set_defaults(func=run)


#: Subcommand registrars besides predict.
_EXTRA_COMMANDS: list = [_add_make_bags, _add_analyze, _add_replay, _add_demo]


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``ck-attitude``; return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    sub = parser._subparsers._group_actions[0].choices[args.command]
    try:
        return args.func(args, sub)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == '__main__':
    sys.exit(main())
