<?xml version="1.0" encoding="UTF-8"?>
<connections>
    <connection from="approach" to="study" fromLane="0" toLane="1"/>
    <connection from="approach" to="study" fromLane="1" toLane="2"/>
    <connection from="approach" to="study" fromLane="2" toLane="3"/>
    <connection from="approach" to="study" fromLane="3" toLane="4"/>
    <connection from="approach" to="study" fromLane="4" toLane="5"/>
    <connection from="onramp"   to="study" fromLane="0" toLane="0"/>
    <connection from="study" to="offramp" fromLane="0" toLane="0"/>
    <connection from="study" to="down" fromLane="1" toLane="0"/>
    <connection from="study" to="down" fromLane="2" toLane="1"/>
    <connection from="study" to="down" fromLane="3" toLane="2"/>
    <connection from="study" to="down" fromLane="4" toLane="3"/>
    <connection from="study" to="down" fromLane="5" toLane="4"/>
</connections>
