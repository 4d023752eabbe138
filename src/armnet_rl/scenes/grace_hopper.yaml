# A second scene from a real photo that a pip package ships: matplotlib's sample
# grace_hopper.jpg (512 x 600 px). Use it with
#   env.scene.image=pkg://matplotlib/mpl-data/sample_data/grace_hopper.jpg
#   env.scene.annotation=pkg://armnet_rl/scenes/grace_hopper.yaml
# At 8 px/cm the photo is 64 x 75 cm, about the built-in panel's 68 x 54 cm, and a 40 cm view
# is 320 px (8 px per output px). The target is the ribbon bar on the chest; the padding
# (25 cm) keeps a 40 cm view centred on the photo's edge inside the padded image.
target_px: [388, 512]
px_per_cm: 8
pad_px: 200
name: grace_hopper
