<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <!-- Lane width 3.66 m (12 ft), as on US-101; lane 0 is the rightmost in SUMO. -->
    <edge id="approach" from="a"  to="b"  numLanes="5" speed="29.06" width="3.66"/>
    <edge id="onramp"   from="r1" to="b"  numLanes="1" speed="20.0"  width="3.66"/>
    <edge id="study"    from="b"  to="c"  numLanes="6" speed="29.06" width="3.66"/>
    <edge id="down"     from="c"  to="d"  numLanes="5" speed="29.06" width="3.66"/>
    <edge id="offramp"  from="c"  to="r2" numLanes="1" speed="20.0"  width="3.66"/>
</edges>
