#!/usr/bin/env python3
"""Checks of the DOM that headless Chromium dumped for the afdi web page (run by
browser-check.sh; Python standard library only).

    browser_check.py json FILE KEY.PATH      print a member of a JSON file (e.g. result.classifier_id)
    browser_check.py matrix CLASSIFIER.json DOM.html
        the page shows that classifier's confusion matrix: one cell per (predicted, actual) pair
        of its classes, each with the count and the rate as the page formats them (`91.0%`), and
        the classifier's ROC charts with its AUC values
    browser_check.py missing ID DOM.html
        the page shows an error for an unknown classifier id, and no confusion matrix
    browser_check.py active ACTIVE_ID OTHER_ID DOM.html
        the list shows ACTIVE_ID as active and offers a "Make active" button on OTHER_ID (in
        its row and in its detail), and none on the active one
    browser_check.py usercase CASE.json DOM.html
        the user case of CASE.json (GET /cases/{id}) is shown as user-defined with its report:
        the data rank and every confounded set's description; and the page fits its window
        (no sideways scrolling)

Exits 0 when the check holds; otherwise prints what is wrong and exits 1.
"""

import json
import math
import re
import sys
from html.parser import HTMLParser

VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}


class Node:
    def __init__(self, tag, attrs, parent):
        self.tag = tag
        self.attrs = dict(attrs)
        self.parent = parent
        self.children = []

    def text(self):
        return "".join(c if isinstance(c, str) else c.text() for c in self.children)

    def iter(self):
        for c in self.children:
            if isinstance(c, Node):
                yield c
                yield from c.iter()

    def find_all(self, pred):
        return [n for n in self.iter() if pred(n)]

    def classes(self):
        return set((self.attrs.get("class") or "").split())

    def hidden(self):
        n = self
        while n is not None:
            if "hidden" in n.attrs:
                return True
            n = n.parent
        return False


class TreeBuilder(HTMLParser):
    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.root = Node("#document", [], None)
        self.cur = self.root

    def handle_starttag(self, tag, attrs):
        node = Node(tag, attrs, self.cur)
        self.cur.children.append(node)
        if tag not in VOID:
            self.cur = node

    def handle_startendtag(self, tag, attrs):
        self.cur.children.append(Node(tag, attrs, self.cur))

    def handle_endtag(self, tag):
        n = self.cur
        while n is not None and n.tag != tag:
            n = n.parent
        if n is not None and n.parent is not None:
            self.cur = n.parent

    def handle_data(self, data):
        self.cur.children.append(data)


def parse(path):
    with open(path, encoding="utf-8") as f:
        b = TreeBuilder()
        b.feed(f.read())
        b.close()
        return b.root


def load_json(path):
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def norm(s):
    return re.sub(r"\s+", " ", s).strip()


def pct_ok(text, rate):
    """`text` is the page's `(100 * rate).toFixed(1) + "%"` (allowing for JS and Python rounding a tie differently)."""
    m = re.fullmatch(r"(\d+\.\d)%", text)
    return bool(m) and abs(float(m.group(1)) - 100.0 * rate) <= 0.05 + 1e-9


def fixed3_ok(text, value):
    m = re.fullmatch(r"(\d+\.\d{3})", text)
    return bool(m) and abs(float(m.group(1)) - value) <= 0.0005 + 1e-9


def body_state(doc):
    for n in doc.iter():
        if n.tag == "body":
            return n.attrs.get("data-state")
    return None


def check_matrix(classifier_path, dom_path):
    c = load_json(classifier_path)
    doc = parse(dom_path)
    problems = []
    cid = c["id"]
    a = c["assessment"]
    classes = a["classes"]

    state = body_state(doc)
    if state != "ready":
        problems.append(f'body[data-state] is {state!r}, expected "ready" (the page did not finish loading)')

    tables = doc.find_all(lambda n: n.tag == "table" and n.attrs.get("data-testid") == "confusion-matrix")
    if len(tables) != 1:
        problems.append(f'expected one table[data-testid="confusion-matrix"], found {len(tables)}')
        return problems
    t = tables[0]
    if t.hidden():
        problems.append("the confusion matrix is inside a hidden element")
    if t.attrs.get("data-classifier-id") != cid:
        problems.append(f"the matrix is of classifier {t.attrs.get('data-classifier-id')!r}, expected {cid}")

    names = {k["id"]: k["name"] for k in c.get("classes", [])}
    headers = [n for n in t.find_all(lambda n: n.tag == "th" and n.attrs.get("scope") == "col")]
    got_cols = [h.attrs.get("data-scenario") for h in headers]
    if got_cols != classes:
        problems.append(f"column headers {got_cols}, expected the classes {classes}")
    for h in headers:
        sid = h.attrs.get("data-scenario")
        if sid in names and names[sid] not in norm(h.text()):
            problems.append(f"column header of {sid} does not name it {names[sid]!r}: {norm(h.text())!r}")
    rows = [n.attrs.get("data-scenario") for n in t.find_all(lambda n: n.tag == "th" and n.attrs.get("scope") == "row" and "data-scenario" in n.attrs)]
    if rows != classes:
        problems.append(f"row headers {rows}, expected the classes {classes}")

    cells = {}
    for td in t.find_all(lambda n: n.tag == "td" and "data-predicted" in n.attrs):
        key = (td.attrs.get("data-predicted"), td.attrs.get("data-actual"))
        if key in cells:
            problems.append(f"two cells for predicted={key[0]}, actual={key[1]}")
        cells[key] = td
    expected = {(p, q) for p in classes for q in classes}
    if set(cells) != expected:
        problems.append(f"cells for {sorted(set(cells))}, expected every (predicted, actual) pair of {classes}")

    checked = 0
    for i, p in enumerate(classes):
        for j, q in enumerate(classes):
            td = cells.get((p, q))
            if td is None:
                continue
            rate, count = a["confusion"][i][j], a["counts"][i][j]
            spans = {cls: norm(n.text()) for n in td.find_all(lambda n: n.tag == "span") for cls in n.classes()}
            rate_text, count_text = spans.get("cm-rate"), spans.get("cm-count")
            where = f"cell predicted={p}, actual={q}"
            if rate_text is None or not pct_ok(rate_text, rate):
                problems.append(f"{where}: rate shown {rate_text!r}, expected {100 * rate:.1f}% (rate {rate})")
            if count_text != str(count):
                problems.append(f"{where}: count shown {count_text!r}, expected {count}")
            if td.attrs.get("data-count") != str(count):
                problems.append(f"{where}: data-count {td.attrs.get('data-count')!r}, expected {count}")
            try:
                if not math.isclose(float(td.attrs.get("data-rate", "nan")), rate, rel_tol=1e-12, abs_tol=1e-12):
                    problems.append(f"{where}: data-rate {td.attrs.get('data-rate')!r}, expected {rate}")
            except ValueError:
                problems.append(f"{where}: data-rate {td.attrs.get('data-rate')!r} is not a number")
            checked += 1

    # the comparison charts: one ROC chart per fault, whose legend gives this classifier's AUC
    for curve in a["roc"]:
        fault = curve["fault"]
        for testid, key, what in (("roc-chart", "auc", "AUC"), ("ccr-chart", "auc_ccr", "AUC (CCR)")):
            figs = doc.find_all(lambda n: n.tag == "figure" and n.attrs.get("data-testid") == testid and n.attrs.get("data-fault") == fault)
            if len(figs) != 1:
                problems.append(f'expected one figure[data-testid="{testid}"][data-fault="{fault}"], found {len(figs)}')
                continue
            fig = figs[0]
            if not fig.find_all(lambda n: n.tag == "svg"):
                problems.append(f"{testid} of {fault} has no svg")
            values = fig.find_all(lambda n: n.tag == "text" and n.attrs.get("data-classifier-id") == cid)
            if len(values) != 1:
                problems.append(f"{testid} of {fault}: expected one legend value of {cid}, found {len(values)}")
            elif not fixed3_ok(norm(values[0].text()), curve[key]):
                problems.append(f"{testid} of {fault}: {what} shown {norm(values[0].text())!r}, expected {curve[key]:.3f}")
            lines = fig.find_all(lambda n: n.tag == "polyline" and n.attrs.get("data-classifier-id") == cid)
            if len(lines) != 1:
                problems.append(f"{testid} of {fault}: expected one curve of {cid}, found {len(lines)}")
            elif len(lines[0].attrs.get("points", "").split()) != len(curve["points"]):
                problems.append(f"{testid} of {fault}: the curve has {len(lines[0].attrs.get('points', '').split())} points, expected {len(curve['points'])}")

    if not problems:
        print(f"browser-check: the page shows the {len(classes)}x{len(classes)} confusion matrix of {cid} "
              f"({checked} cells: counts and rates) and its {len(a['roc'])} ROC and CCR curves with their AUCs")
    return problems


def check_missing(cid, dom_path):
    doc = parse(dom_path)
    problems = []
    if body_state(doc) != "ready":
        problems.append(f"body[data-state] is {body_state(doc)!r}, expected \"ready\"")
    boxes = doc.find_all(lambda n: n.attrs.get("data-testid") == "detail-error")
    if len(boxes) != 1 or boxes[0].hidden():
        problems.append("no visible [data-testid=detail-error] for an unknown classifier")
    else:
        text = norm(boxes[0].text())
        if cid not in text or "404" not in text:
            problems.append(f"the error does not name the id and the 404: {text!r}")
    for t in doc.find_all(lambda n: n.attrs.get("data-testid") == "confusion-matrix"):
        if not t.hidden():
            problems.append("a confusion matrix is shown for an unknown classifier")
    if not problems:
        print(f"browser-check: an unknown classifier shows the API's error: {norm(boxes[0].text())}")
    return problems


def check_active(active_id, other_id, dom_path):
    """The list offers "Make active" (PUT /cases/{case}/active) on the classifier that is not
    active, and shows the other as active, without a button."""
    doc = parse(dom_path)
    problems = []
    if body_state(doc) != "ready":
        problems.append(f"body[data-state] is {body_state(doc)!r}, expected \"ready\"")
    rows = {n.attrs.get("data-classifier-id"): n for n in doc.find_all(lambda n: n.tag == "tr" and "data-classifier-id" in n.attrs)}
    for cid in (active_id, other_id):
        if cid not in rows:
            problems.append(f"no row of classifier {cid} in the list")
    if problems:
        return problems

    def buttons(row):
        return [b for b in row.find_all(lambda n: n.tag == "button" and n.attrs.get("data-testid") == "make-active")]

    def badge(row):
        return any(n.tag == "span" and "badge" in n.classes() and "active" in n.classes() for n in row.iter())

    other = buttons(rows[other_id])
    if len(other) != 1 or other[0].hidden() or other[0].attrs.get("data-classifier-id") != other_id:
        problems.append(f"the classifier that is not active ({other_id}) has no visible Make active button of its own")
    elif norm(other[0].text()) != "Make active":
        problems.append(f"its button reads {norm(other[0].text())!r}")
    if badge(rows[other_id]):
        problems.append(f"{other_id} is shown as active")
    if buttons(rows[active_id]):
        problems.append(f"the active classifier {active_id} has a Make active button")
    if not badge(rows[active_id]):
        problems.append(f"the active classifier {active_id} is not shown as active")
    detail = doc.find_all(lambda n: n.attrs.get("id") == "detail-meta")
    if not detail or not [b for b in detail[0].find_all(lambda n: n.tag == "button" and n.attrs.get("data-testid") == "make-active")]:
        problems.append(f"the detail of {other_id} offers no Make active button")
    if not problems:
        print(f"browser-check: the list marks {active_id} active and offers Make active on {other_id} (row and detail)")
    return problems


def check_usercase(case_path, dom_path):
    """A user case shows its source and its report; the page is no wider than its window."""
    case = load_json(case_path)
    doc = parse(dom_path)
    problems = []
    if body_state(doc) != "ready":
        problems.append(f"body[data-state] is {body_state(doc)!r}, expected \"ready\"")
    cards = doc.find_all(lambda n: n.tag == "article" and n.attrs.get("data-case") == case["id"])
    if len(cards) != 1:
        return problems + [f"{len(cards)} case cards of {case['id']}, expected 1"]
    card = cards[0]
    if card.attrs.get("data-source") != "user" or "user-defined" not in norm(card.text()):
        problems.append(f"the card of {case['id']} does not say it is user-defined")
    reports = card.find_all(lambda n: n.attrs.get("data-testid") == "model-report")
    if len(reports) != 1:
        return problems + [f"the card of {case['id']} has {len(reports)} reports, expected 1"]
    report, text = case["report"], norm(reports[0].text())
    data = [i for i in report["information"] if not i["prior"]][0]
    ranks = reports[0].find_all(lambda n: n.attrs.get("data-testid") == "rank-data")
    if not ranks or norm(ranks[0].text()) != f"{data['rank']} of {data['size']}":
        problems.append(f"the report does not show the data rank {data['rank']} of {data['size']}")
    for d in report["confounded"]:
        if norm(d["description"]) not in text:
            problems.append(f"the report does not say {d['description']!r}")
    for w in report["warnings"]:
        if norm(w["message"]) not in text:
            problems.append(f"the report does not show the warning {w['kind']}")
    body = [n for n in doc.iter() if n.tag == "body"][0]
    try:
        page, window = int(body.attrs["data-page-width"]), int(body.attrs["data-viewport-width"])
        if page > window:
            problems.append(f"the page is {page} px wide in a {window} px window (sideways scrolling)")
    except (KeyError, ValueError):
        problems.append("body[data-page-width] / [data-viewport-width] missing")
        page = window = None
    if not problems:
        print(f"browser-check: {case['id']} is shown as user-defined with its report "
              f"(rank {data['rank']} of {data['size']}, {len(report['confounded'])} confounded set(s)); "
              f"the page is {page} px wide in its {window} px window")
    return problems


def check_staircase(case_path, classifier_path, dom_path):
    """A dynamic classifier's page draws each input's levels: the pre-test phase at the nominal,
    then every level of the design, as a share of the input's range, from its switching time (the
    page's chart frame: x = 42 + t / t_end * 230, y = 8 + (1 - share) * 222)."""
    case, classifier = load_json(case_path), load_json(classifier_path)
    doc = parse(dom_path)
    problems = []
    figures = doc.find_all(lambda n: n.attrs.get("data-testid") == "staircase")
    if not figures:
        return [f"no input staircase on the page of classifier {classifier['id']}"]
    steps = case["test"]["steps"]
    design = classifier["design"]
    end = case["test"]["sample_times_s"][-1]
    switch = case["test"]["switch_time_s"]
    if f"switch[2]" in design:
        starts = [0.0, switch] + [design[f"switch[{j}]"] for j in range(2, steps + 1)]
    else:
        starts = [0.0] + [switch + (end - switch) * j / steps for j in range(steps)]
    want_x = [round(42 + t / end * 230, 2) for t in starts]
    for name in ("u1", "u2"):
        lines = figures[0].find_all(lambda n: n.tag == "polyline" and n.attrs.get("data-input") == name)
        if len(lines) != 1:
            problems.append(f"{len(lines)} staircase lines of {name}, expected 1")
            continue
        first = [i for i in case["inputs"] if i["name"] == f"{name}[1]"][0]
        span = first["upper"] - first["lower"]
        want = [first["nominal"]] + [design[f"{name}[{j}]"] for j in range(1, steps + 1)]
        want_y = [round(8 + (1 - (v - first["lower"]) / span) * 222, 2) for v in want]
        pts = [tuple(float(c) for c in p.split(",")) for p in lines[0].attrs.get("points", "").split()]
        got_y = [pts[2 * k][1] for k in range(len(pts) // 2)]
        got_x = [pts[2 * k][0] for k in range(len(pts) // 2)]
        if len(got_y) != len(want_y) or any(abs(a - b) > 0.011 for a, b in zip(got_y, want_y)):
            problems.append(f"{name}: levels drawn at y = {got_y}, expected {want_y} (nominal, then {steps} levels)")
        if len(got_x) != len(want_x) or any(abs(a - b) > 0.011 for a, b in zip(got_x, want_x)):
            problems.append(f"{name}: levels start at x = {got_x}, expected {want_x} (t = {starts} s)")
    if not problems:
        print(f"browser-check: classifier {classifier['id']} shows its {steps}-level input staircase, levels from t = {starts} s")
    return problems


def main(argv):
    if len(argv) == 4 and argv[1] == "json":
        value = load_json(argv[2])
        for part in argv[3].split("."):
            value = value[int(part)] if isinstance(value, list) else value.get(part) if isinstance(value, dict) else None
        print("" if value is None else value)
        return 0
    if len(argv) == 4 and argv[1] == "matrix":
        problems = check_matrix(argv[2], argv[3])
    elif len(argv) == 4 and argv[1] == "missing":
        problems = check_missing(argv[2], argv[3])
    elif len(argv) == 4 and argv[1] == "usercase":
        problems = check_usercase(argv[2], argv[3])
    elif len(argv) == 5 and argv[1] == "staircase":
        problems = check_staircase(argv[2], argv[3], argv[4])
    elif len(argv) == 5 and argv[1] == "active":
        problems = check_active(argv[2], argv[3], argv[4])
    else:
        print(__doc__, file=sys.stderr)
        return 2
    for p in problems:
        print(f"browser-check: FAIL: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
