"""A picture of the sidebar panel, drawn from the panel's real ``draw()`` calls.

The ``bpy`` module has no window to screenshot, so this records what
``VIEW3D_PT_scan_retarget.draw`` lays out (labels, properties with their
current values, operator buttons with their labels) and paints it in
Blender's dark theme with Pillow.

    python -m addon.panel_picture docs/panel.png out/demo/retarget.blend

With a ``.blend`` saved by the demo, the panel shows that file's real state and last-run summary.
"""
from __future__ import annotations

import sys
from pathlib import Path


class _Recorder:
    def __init__(self, rows, depth=0, kind="column"):
        self.rows, self.depth, self.kind, self.scale_y = rows, depth, kind, 1.0

    def _sub(self, kind):
        self.rows.append(("begin", kind, self.depth + 1))
        return _Recorder(self.rows, self.depth + 1, kind)

    def column(self, align=False):
        return self._sub("column")

    def row(self, align=False):
        r = self._sub("row")
        return r

    def box(self):
        return self._sub("box")

    def label(self, text="", icon="NONE"):
        self.rows.append(("label", text, self.depth))

    def prop(self, data, name, text=None, **kw):
        p = data.bl_rna.properties[name]
        value = getattr(data, name)
        if p.type == "ENUM":
            value = next((i.name for i in p.enum_items if i.identifier == value), value)
        elif p.type == "FLOAT":
            value = f"{value:.1f}"
        elif p.type == "BOOLEAN":
            value = "[x]" if value else "[ ]"
        self.rows.append(("prop", f"{text or p.name}: {value}", self.depth))

    def prop_search(self, data, name, search_data, search_name, text=None, **kw):
        self.rows.append(("prop", f"{text or name}: {getattr(data, name) or '-'}", self.depth))

    def operator(self, idname, text=None, icon="NONE", **kw):
        import bpy
        mod, op = idname.split(".")
        label = text or getattr(getattr(bpy.ops, mod), op).get_rna_type().name
        self.rows.append(("button", label, self.depth))

        class _Props:
            pass
        return _Props()


def record(context):
    from scan_retarget.panels.sidebar import VIEW3D_PT_scan_retarget
    rows = []

    class _Self:
        layout = _Recorder(rows)
    VIEW3D_PT_scan_retarget.draw(_Self(), context)
    return rows


def paint(rows, path, title="Scan Retarget", width=460):
    from PIL import Image, ImageDraw, ImageFont
    font = ImageFont.load_default(size=17)
    lines = [r for r in rows if r[0] != "begin"]
    h = 60 + 34 * len(lines)
    img = Image.new("RGB", (width, h), (48, 48, 48))
    d = ImageDraw.Draw(img)
    d.rectangle([0, 0, width, 40], fill=(61, 61, 61))
    d.text((14, 10), "v  " + title, fill=(230, 230, 230), font=font)
    d.text((width - 80, 10), "Retarget", fill=(150, 150, 150), font=font)
    y = 52
    for kind, text, depth in lines:
        x = 12 + 10 * (depth - 1 if depth else 0)
        if kind == "button":
            d.rounded_rectangle([x, y, width - 12, y + 28], 5, fill=(84, 84, 84))
            d.text(((x + width - 12) // 2, y + 14), text, fill=(235, 235, 235), font=font, anchor="mm")
        elif kind == "prop":
            d.rounded_rectangle([x, y, width - 12, y + 28], 5, fill=(34, 34, 34))
            d.text((x + 10, y + 5), text, fill=(220, 220, 220), font=font)
        else:
            d.text((x + 4, y + 5), text, fill=(200, 200, 200), font=font)
        y += 34
    img.save(path)


def main(argv=None):
    argv = argv or sys.argv[1:]
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "ops"))
    import bpy
    from headless import load_extension
    load_extension()
    if len(argv) > 1:
        bpy.ops.wm.open_mainfile(filepath=str(Path(argv[1]).resolve()))
    out = argv[0] if argv else "docs/panel.png"
    paint(record(bpy.context), out)
    print("wrote", out)


if __name__ == "__main__":
    main()
