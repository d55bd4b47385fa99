# The av2 preset over all 26 evaluated Argoverse 2 categories (the 20 head classes of the
# paper's Table III plus TRUCK, WHEELED_RIDER, MESSAGE_BOARD_TRAILER, WHEELED_DEVICE,
# WHEELCHAIR, DOG); everything else, anchors and GT sampling included, is av2's.
description: Argoverse 2 with all 26 evaluated categories (otherwise the av2 preset)
base: av2
dataset:
  name: av2
  classes: &all26 [REGULAR_VEHICLE, PEDESTRIAN, BICYCLIST, MOTORCYCLIST, WHEELED_RIDER, BOLLARD,
                   CONSTRUCTION_CONE, SIGN, CONSTRUCTION_BARREL, STOP_SIGN,
                   MOBILE_PEDESTRIAN_CROSSING_SIGN, LARGE_VEHICLE, BUS, BOX_TRUCK, TRUCK,
                   VEHICULAR_TRAILER, TRUCK_CAB, SCHOOL_BUS, ARTICULATED_BUS,
                   MESSAGE_BOARD_TRAILER, BICYCLE, MOTORCYCLE, WHEELED_DEVICE, WHEELCHAIR,
                   STROLLER, DOG]
eval:
  metric:
    name: av2
    config:
      categories: *all26
