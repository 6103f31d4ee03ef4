"""Next Variation: every gap of the active armature's action, or the selected gap, filled again
with the next seed (core.variation), in an undo step that names the seed."""
import bpy
from bpy.props import BoolProperty

from ..blender import refill, seeds
from ..core import variation
from . import operators
from .menus import selected_gap


def next_variation(obj, settings, model, gap=None):
    """Refill every gap of obj's action with the panel's seed + 1, or only `gap` (first, last
    key) with the seed stored for it + 1 (the other gaps keep theirs); the panel's seed becomes
    the new one. Returns (seed, FillResult); on an error the stored seeds are as they were."""
    action = obj.animation_data.action
    kwargs = operators.fill_kwargs(settings)
    del kwargs["keyframes"], kwargs["seed"]
    before = seeds.stored(action)
    seed = settings.seed + 1 if gap is None else variation.seed_at(before, *gap) + 1
    try:
        if gap is None:
            result = refill.refill_action(obj, model=model, seed=seed, **kwargs)
        else:
            seeds.store(action, gap, seed)  # refill_action fills the gaps whose seed changed
            result = refill.refill_action(obj, model=model, **kwargs)
    except Exception:
        action[seeds.SEEDS] = {f"{a}:{b}": s for (a, b), s in before.items()}
        raise
    settings.seed = seed
    return seed, result


class ANIM_OT_sar_next_variation(bpy.types.Operator):
    """Fill the gaps again with the next variation seed: another plausible fill of the same keys"""
    bl_idname = "anim.sar_next_variation"
    bl_label = "Next Variation"
    bl_options = {'REGISTER'}  # execute pushes the undo step itself, named with its seed
    selected_gap: BoolProperty(name="Selected Gap", description="Only the gap between the two "
                               "selected keys", default=False, options={'SKIP_SAVE'})

    @classmethod
    def poll(cls, context):
        ob = context.active_object
        if ob is None or ob.type != 'ARMATURE' or ob.animation_data is None \
                or ob.animation_data.action is None:
            cls.poll_message_set("Select an armature with an action")
            return False
        return True

    def execute(self, context):
        obj, s = context.active_object, context.scene.sar

        def run():
            model = operators.fill_model(s)
            return next_variation(obj, s, model, selected_gap(obj) if self.selected_gap else None)

        done = operators.restoring(self, obj, run)
        if done is None:
            return {'CANCELLED'}
        seed, result = done
        bpy.ops.ed.undo_push(message=operators.undo_name(self.bl_label, seed, s.quality.lower()))
        self.report({'INFO'}, f"Variation seed {seed}: filled {result.written} frames in "
                              f"{result.windows} gaps")
        return {'FINISHED'}


classes = (ANIM_OT_sar_next_variation,)
register, unregister = bpy.utils.register_classes_factory(classes)
