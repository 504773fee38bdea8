"""Pictures of the sidebar and of the Import Scan Sequence dialog, drawn from their real ``draw()`` calls.

The ``bpy`` module has no window to screenshot, so, as ``dev/panel_picture.py`` does, this records
what the panel's and the operator's ``draw`` lay out (labels, properties with their current values,
operator buttons, a progress bar; rows side by side) and paints it in Blender's dark theme with Pillow.
The scene is real: the bundled demo imported and retargeted through the operators.

    .venv/bin/python tests/blender_pictures.py docs     # writes docs/panel.png and docs/import_dialog.png
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "nets" / "data" / "demo"


class Node:
    """One recorded layout call: a container ('column', 'row', 'box') with children, or an item."""

    def __init__(self, kind, text="", depth=0, **kw):
        self.kind, self.text, self.children, self.kw = kind, text, [], kw
        self.active, self.scale_y, self.operator_context = True, 1.0, "INVOKE_DEFAULT"
        self.use_property_split = self.use_property_decorate = False
        self.alignment, self.enabled = "EXPAND", True

    # containers
    def _sub(self, kind):
        n = Node(kind)
        n.use_property_split = self.use_property_split
        self.children.append(n)
        return n

    def column(self, align=False, **kw):
        return self._sub("column")

    def row(self, align=False, **kw):
        return self._sub("row")

    def box(self):
        return self._sub("box")

    def split(self, factor=0.5, **kw):
        return self._sub("row")

    # items
    def separator(self, **kw):
        self.children.append(Node("separator"))

    def label(self, text="", icon="NONE", **kw):
        self.children.append(Node("label", text, icon=icon))

    def progress(self, factor=0.0, type="BAR", text=""):
        self.children.append(Node("progress", text, factor=factor))

    def operator(self, idname, text=None, icon="NONE", **kw):
        import bpy
        mod, op = idname.split(".")
        label = text or getattr(getattr(bpy.ops, mod), op).get_rna_type().name
        self.children.append(Node("button", label, icon=icon))

        class _Props:
            pass
        return _Props()

    def prop(self, data, name, text=None, **kw):
        p = data.bl_rna.properties[name]
        value = getattr(data, name)
        label = p.name if text is None else text
        if p.type == "ENUM":
            kind, value = "enum", next((i.name for i in p.enum_items if i.identifier == value), value)
        elif p.type == "BOOLEAN":
            kind = "bool"
        elif p.type == "POINTER":
            kind, value = "pointer", getattr(value, "name", "")
        elif p.type == "FLOAT":
            kind, value = "number", f"{value:.2f}".rstrip("0").rstrip(".") if value != int(value) else f"{value:.0f}"
        elif p.type == "INT":
            kind, value = "number", str(value)
        else:
            kind = "text"
        self.children.append(Node(kind, label, value=value, split=self.use_property_split))

    def prop_search(self, data, name, search_data, search_name, text=None, **kw):
        self.prop(data, name, text=text)


# -- painting ------------------------------------------------------------------------------------------------

BG, PANEL, HEADER, FIELD, BUTTON, TEXT, DIM = (48, 48, 48), (61, 61, 61), (40, 40, 40), (29, 29, 29), \
    (84, 84, 84), (229, 229, 229), (160, 160, 160)
ACCENT, CHECK = (71, 114, 179), (84, 132, 204)
ROW = 30


def _font(size=15, bold=False):
    from PIL import ImageFont
    name = "DejaVuSans-Bold.ttf" if bold else "DejaVuSans.ttf"
    for d in ("/usr/share/fonts/truetype/dejavu", "/usr/share/fonts/dejavu"):
        if os.path.exists(os.path.join(d, name)):
            return ImageFont.truetype(os.path.join(d, name), size)
    return ImageFont.load_default(size=size)


def height(n: Node) -> int:
    if n.kind in ("column", "box"):
        h = sum(height(c) for c in n.children) + (12 if n.kind == "box" else 0)
        return h
    if n.kind == "row":
        return max([height(c) for c in n.children] or [0]) if n.scale_y == 1 else int(ROW * n.scale_y) + 4
    if n.kind == "separator":
        return 10
    return ROW + 2


def paint_node(d, n: Node, x0, y, x1, font):
    """Paint ``n`` in [x0, x1] from y down; returns the y below it."""
    if n.kind == "box":
        h = height(n)
        d.rounded_rectangle([x0, y, x1, y + h - 4], 6, fill=PANEL, outline=(70, 70, 70))
        yy = y + 6
        for c in n.children:
            yy = paint_node(d, c, x0 + 8, yy, x1 - 8, font)
        return y + h
    if n.kind == "column":
        for c in n.children:
            y = paint_node(d, c, x0, y, x1, font)
        return y
    if n.kind == "row":
        kids = n.children or []
        if not kids:
            return y
        w = (x1 - x0 - 4 * (len(kids) - 1)) / len(kids)
        h = height(n)
        for i, c in enumerate(kids):
            if n.scale_y != 1 and c.kind == "button":
                c.kw["tall"] = h - 4
            paint_node(d, c, int(x0 + i * (w + 4)), y, int(x0 + i * (w + 4) + w), font)
        return y + h
    if n.kind == "separator":
        return y + 10
    h = n.kw.get("tall", ROW - 4)
    cy = y + h // 2 + 1
    if n.kind == "label":
        mark = {"ERROR": "\u26a0 ", "INFO": "\u2139 "}.get(n.kw.get("icon"), "")
        d.text((x0 + 4, cy), mark + n.text, fill=TEXT, font=font, anchor="lm")
    elif n.kind == "button":
        d.rounded_rectangle([x0, y, x1, y + h], 5, fill=BUTTON)
        d.text(((x0 + x1) // 2, cy), n.text, fill=TEXT, font=font, anchor="mm")
    elif n.kind == "progress":
        f = float(n.kw.get("factor", 0))
        d.rounded_rectangle([x0, y, x1, y + h], 5, fill=FIELD)
        d.rounded_rectangle([x0, y, x0 + max(10, int((x1 - x0) * f)), y + h], 5, fill=ACCENT)
        d.text(((x0 + x1) // 2, cy), n.text, fill=TEXT, font=font, anchor="mm")
    elif n.kind == "bool":
        d.rounded_rectangle([x0 + 4, cy - 8, x0 + 20, cy + 8], 3, fill=CHECK if n.kw["value"] else FIELD)
        if n.kw["value"]:
            d.line([(x0 + 7, cy), (x0 + 11, cy + 4), (x0 + 17, cy - 5)], fill=(255, 255, 255), width=2)
        d.text((x0 + 28, cy), n.text, fill=TEXT, font=font, anchor="lm")
    else:   # a field with its label on the left
        split = x0 + int((x1 - x0) * 0.42)
        d.text((split - 8, cy), n.text, fill=DIM, font=font, anchor="rm")
        d.rounded_rectangle([split, y, x1, y + h], 5, fill=FIELD if n.kind != "enum" else BUTTON)
        value = str(n.kw.get("value", ""))
        if n.kind == "pointer":
            value = ("\u25b3 " + value) if value else ""
        if n.kind == "number":
            d.text(((split + x1) // 2, cy), value, fill=TEXT, font=font, anchor="mm")
        else:
            d.text((split + 8, cy), value, fill=TEXT, font=font, anchor="lm")
        if n.kind == "enum":
            d.text((x1 - 10, cy), "\u25be", fill=TEXT, font=font, anchor="rm")
    return y + ROW + 2


def panel_image(root: Node, title: str, width=430, tab="Retarget"):
    from PIL import Image, ImageDraw
    font, bold = _font(15), _font(15, True)
    h = 56 + height(root) + 10
    img = Image.new("RGB", (width + 34, h), BG)
    d = ImageDraw.Draw(img)
    d.rectangle([width, 0, width + 34, h], fill=HEADER)   # the sidebar's tabs
    tab_img = Image.new("RGB", (110, 30), PANEL)
    ImageDraw.Draw(tab_img).text((55, 15), tab, fill=TEXT, font=font, anchor="mm")
    img.paste(tab_img.rotate(90, expand=True), (width + 2, 8))
    d.rectangle([0, 0, width - 1, 38], fill=PANEL)
    d.text((14, 19), "\u25be  " + title, fill=TEXT, font=bold, anchor="lm")
    paint_node(d, root, 12, 50, width - 12, font)
    return img


def record_panel(context):
    from scan_retarget.panels.sidebar import VIEW3D_PT_scan_retarget
    root = Node("column")

    class _Self:
        layout = root
    VIEW3D_PT_scan_retarget.draw(_Self(), context)
    return root


def record_operator(idname: str, **values):
    """The operator's own draw() over its properties (defaults, or ``values``)."""
    import bpy
    mod, op = idname.split(".")
    rna = getattr(getattr(bpy.ops, mod), op).get_rna_type()
    cls = getattr(bpy.types, rna.identifier)
    root = Node("column")

    class _Op:
        bl_rna = rna
        layout = root
    me = _Op()
    for p in rna.properties:
        if p.identifier != "rna_type":
            setattr(me, p.identifier, values.get(p.identifier, getattr(p, "default", "")))
    cls.draw(me, bpy.context)
    return root


def dialog_image(op_root: Node, folder: Path, title: str, confirm: str, width=1100, height_px=560):
    """A file browser like Blender's: folder path, file list, the operator's options on the right."""
    from PIL import Image, ImageDraw
    font, bold, small = _font(15), _font(15, True), _font(13)
    img = Image.new("RGB", (width, height_px), BG)
    d = ImageDraw.Draw(img)
    side = 380
    d.rectangle([0, 0, width, 34], fill=HEADER)
    d.text((14, 17), title, fill=TEXT, font=bold, anchor="lm")
    d.rectangle([0, 34, width - side, 74], fill=PANEL)
    d.rounded_rectangle([12, 42, width - side - 12, 66], 5, fill=FIELD)
    shown = f"\u2026/scan_retarget/{folder.relative_to(ROOT)}/" if folder.is_relative_to(ROOT) else f"{folder}/"
    d.text((22, 54), shown, fill=TEXT, font=font, anchor="lm")
    files = sorted(folder.iterdir())
    y = 84
    d.text((24, y + 8), "Name", fill=DIM, font=small, anchor="lm")
    d.text((width - side - 150, y + 8), "Size", fill=DIM, font=small, anchor="lm")
    y += 22
    for i, f in enumerate(files[:14] + ([None] if len(files) > 14 else [])):
        if f is None:
            d.text((40, y + 11), f"... {len(files) - 14} more", fill=DIM, font=font, anchor="lm")
            break
        if i % 2:
            d.rectangle([8, y, width - side - 8, y + 22], fill=(53, 53, 53))
        d.text((40, y + 11), f.name, fill=TEXT, font=font, anchor="lm")
        d.text((width - side - 150, y + 11), f"{f.stat().st_size // 1024} KiB", fill=DIM, font=font, anchor="lm")
        y += 24
    # the operator's options (its draw()), as Blender's file browser shows them in the side region
    d.rectangle([width - side, 34, width, height_px], fill=PANEL)
    d.text((width - side + 14, 54), "\u25be  Options", fill=TEXT, font=bold, anchor="lm")
    paint_node(d, op_root, width - side + 10, 74, width - 12, font)
    d.text((width - side + 14, 74 + height(op_root) + 24), "Filter: " + op_root.kw.get("glob", ""), fill=DIM,
           font=small, anchor="lm")
    # the bottom bar: file name and the confirm button
    d.rectangle([0, height_px - 48, width - side, height_px], fill=HEADER)
    d.rounded_rectangle([12, height_px - 38, width - side - 330, height_px - 12], 5, fill=FIELD)
    d.rounded_rectangle([width - side - 320, height_px - 38, width - side - 130, height_px - 12], 5, fill=ACCENT)
    d.text((width - side - 225, height_px - 25), confirm, fill=TEXT, font=font, anchor="mm")
    d.rounded_rectangle([width - side - 120, height_px - 38, width - side - 12, height_px - 12], 5, fill=BUTTON)
    d.text((width - side - 66, height_px - 25), "Cancel", fill=TEXT, font=font, anchor="mm")
    return img


def main(out: Path) -> None:
    import bpy
    sys.path.insert(0, str(ROOT / "ops"))
    from headless import load_extension
    load_extension()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ops = bpy.ops.scan_retarget
    ops.import_scans(directory=str(DEMO / "source"))
    ops.import_target(filepath=str(DEMO / "target.ply"))
    ops.retarget()
    ctx = bpy.context
    idle = panel_image(record_panel(ctx), "Scan Retarget")
    # the same panel while a run is in progress (the modal Retarget's progress bar; Esc cancels)
    from scan_retarget.ops import retarget as rt
    job = rt.RetargetJob(ctx)
    job.step(max_frames=17)
    rt._RUNNING[:] = [job]
    running = panel_image(record_panel(ctx), "Scan Retarget")
    rt._RUNNING.clear()
    from PIL import Image, ImageDraw
    pad = 24
    both = Image.new("RGB", (idle.width + running.width + 3 * pad, max(idle.height, running.height) + 2 * pad + 24),
                     (35, 35, 35))
    d = ImageDraw.Draw(both)
    f = _font(15)
    d.text((pad, pad // 2 + 6), "after a run", fill=DIM, font=f, anchor="lm")
    d.text((2 * pad + idle.width, pad // 2 + 6), "while retargeting (Esc cancels)", fill=DIM, font=f, anchor="lm")
    both.paste(idle, (pad, pad + 20))
    both.paste(running, (2 * pad + idle.width, pad + 20))
    out.mkdir(parents=True, exist_ok=True)
    both.save(out / "panel.png")
    root = record_operator("scan_retarget.import_scans")
    root.kw["glob"] = bpy.ops.scan_retarget.import_scans.get_rna_type().properties["filter_glob"].default
    dialog_image(root, DEMO / "source", "Blender File View: File > Import > Scan Sequence (Scan Retarget)",
                 "Import Scan Sequence").save(out / "import_dialog.png")
    print("wrote", out / "panel.png", out / "import_dialog.png")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "docs").resolve())
    sys.stdout.flush()
    os._exit(0)
