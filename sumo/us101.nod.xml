<?xml version="1.0" encoding="UTF-8"?>
<!-- US-101-like study area (after NGSIM US-101, Hollywood Freeway): 640 m with five mainline
     lanes and an auxiliary lane from the on-ramp to the off-ramp; 300 m of road each side. -->
<nodes>
    <node id="a"  x="-300.0" y="0.0"/>
    <node id="b"  x="0.0"    y="0.0"/>
    <node id="c"  x="640.0"  y="0.0"/>
    <node id="d"  x="940.0"  y="0.0"/>
    <node id="r1" x="-250.0" y="-40.0"/>
    <node id="r2" x="900.0"  y="-40.0"/>
</nodes>
